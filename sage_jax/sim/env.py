"""The simulated robot: one task scene, driven by TCP pose + gripper width targets.

High level (the policy's view, at ``spec.fps``)::

    obs = env.reset(seed)           # {"rgb": {"camera0": uint8[H,W,3]}, "proprio": float32[7]}
    res = env.step(action)          # action float32[7]: target TCP xyz, axis-angle, gripper width

Low level (the robot runtime's sim backend, an emulated UR controller at 125/500 Hz)::

    env.set_target(tcp_pose6, width); env.advance(dt); env.observe(); env.tcp_pose(); ...
"""

from __future__ import annotations

import dataclasses
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sage_jax.policy_api import PolicySpec  # noqa: E402
from sage_jax.sim import scene  # noqa: E402
from sage_jax.sim import ur5_kinematics as kin  # noqa: E402
from sage_jax.sim.robot import ArmController  # noqa: E402
from sage_jax.sim.tasks.base import Task  # noqa: E402

FPS = 10.0
SUBSTEP = 0.02  # controller / contact update period inside advance()
GRASP_TOLERANCE_XY = 0.022
GRASP_TOLERANCE_Z = 0.022


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """The observation/action spec of a task, field-compatible with `PolicySpec`."""

    task: str
    fps: float
    cameras: dict
    proprio_dim: int
    action_dim: int
    stage_names: tuple

    @property
    def num_stages(self) -> int:
        return len(self.stage_names)

    def describe(self) -> str:
        cams = ", ".join(f"{k} {tuple(v)}" for k, v in self.cameras.items())
        return (f"task={self.task} fps={self.fps:g} cameras=[{cams}] proprio_dim={self.proprio_dim} "
                f"action_dim={self.action_dim} stages={list(self.stage_names)}")

    def as_policy_spec(self, n_obs_steps: int = 2, n_action_steps: int = 8, horizon: int = 16) -> PolicySpec:
        return PolicySpec(self.task, self.fps, dict(self.cameras), self.proprio_dim, self.action_dim,
                          tuple(self.stage_names), n_obs_steps, n_action_steps, horizon)


@dataclasses.dataclass(frozen=True)
class StepResult:
    obs: dict
    stage: int
    stages_completed: int
    failed: bool
    done: bool
    info: dict


class SimEnv:
    def __init__(self, task: Task, seed: int = 0, image_size: int = 96, fps: float = FPS):
        self.task = task
        self.image_size = int(image_size)
        self.fps = float(fps)
        self.spec = EnvSpec(task.name, self.fps, {scene.CAMERA: (self.image_size, self.image_size, 3)},
                            7, 7, tuple(task.stage_names))
        self.model = mujoco.MjModel.from_xml_string(scene.scene_xml(task.objects_xml(), task.name))
        self.data = mujoco.MjData(self.model)
        self._renderer: mujoco.Renderer | None = None
        m = self.model
        self._arm_qadr = np.array([m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)]
                                   for j in scene.ARM_JOINTS])
        self._finger_qadr = np.array([m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)]
                                      for j in scene.FINGER_JOINTS])
        self._cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, scene.CAMERA)
        self._cam_pos0 = m.cam_pos[self._cam_id].copy()
        self._cam_quat0 = m.cam_quat[self._cam_id].copy()
        self._light_pos0 = m.light_pos.copy()
        self._light_diffuse0 = m.light_diffuse.copy()
        self._mocap: dict[str, int] = {}
        for b in range(m.nbody):
            if m.body_mocapid[b] >= 0:
                self._mocap[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b)] = int(m.body_mocapid[b])
        self.arm = ArmController(scene.MAX_GRIPPER_WIDTH)
        self._seed_rng = np.random.default_rng(seed)
        self.attached: str | None = None
        self._attach_offset = np.eye(4)
        self.step_count = 0
        self.time = 0.0
        self.seed: int | None = None
        self.grasp_checks: list[dict] = []  # one per decided grasp this episode: see `_try_grasp`
        task.env = self

    # ------------------------------------------------------------------ objects (used by tasks)
    def has_body(self, name: str) -> bool:
        return name in self._mocap

    def body_pos(self, name: str) -> np.ndarray:
        return self.data.mocap_pos[self._mocap[name]].copy()

    def body_quat(self, name: str) -> np.ndarray:
        return self.data.mocap_quat[self._mocap[name]].copy()

    def set_body(self, name: str, pos, quat=None) -> None:
        i = self._mocap[name]
        self.data.mocap_pos[i] = pos
        if quat is not None:
            self.data.mocap_quat[i] = quat

    def set_rgba(self, geom: str, rgba) -> None:
        self.model.geom_rgba[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, geom)] = rgba

    def yaw_quat(self, yaw: float) -> np.ndarray:
        return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])

    def body_yaw(self, name: str) -> float:
        """The yaw about z of a mocap body turned only about z (the inverse of `yaw_quat`)."""
        q = self.body_quat(name)
        return float(2.0 * np.arctan2(q[3], q[0]))

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None) -> dict:
        if seed is None:
            seed = int(self._seed_rng.integers(0, 2**31 - 1))
        self.seed = int(seed)
        rng = np.random.default_rng(self.seed)
        self.step_count = 0
        self.time = 0.0
        self.attached = None
        self.grasp_checks = []
        mujoco.mj_resetData(self.model, self.data)
        self._jitter_appearance(rng)
        q0 = kin.HOME_Q + rng.normal(0.0, 0.03, 6)
        self.arm.reset(q0)
        self.task.reset_state()
        self.task.reset(rng)
        self._sync()
        return self.observe()

    def _jitter_appearance(self, rng: np.random.Generator) -> None:
        m = self.model
        m.cam_pos[self._cam_id] = self._cam_pos0 + rng.uniform(-0.004, 0.004, 3)
        axis = rng.normal(size=3)
        angle = np.deg2rad(rng.uniform(0.0, 1.5))
        dq = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis / np.linalg.norm(axis)])
        q = np.zeros(4)
        mujoco.mju_mulQuat(q, dq, self._cam_quat0)
        m.cam_quat[self._cam_id] = q
        m.light_pos[:] = self._light_pos0 + rng.uniform(-0.15, 0.15, self._light_pos0.shape)
        m.light_diffuse[:] = np.clip(self._light_diffuse0 * rng.uniform(0.85, 1.15), 0, 1)

    def step(self, action) -> StepResult:
        action = np.asarray(action, np.float64).reshape(-1)
        if action.shape != (7,):
            raise ValueError(f"env.step: action must be float[7] (TCP xyz, axis-angle, gripper width), "
                             f"got shape {action.shape}")
        self.set_target(action[:6], float(action[6]))
        self.advance(1.0 / self.fps)
        self.step_count += 1
        obs = self.observe()
        stage, completed, failed, done = self.status()
        return StepResult(obs, stage, completed, failed, done, self.info())

    def info(self) -> dict:
        return {"step": self.step_count, "seed": self.seed, "attached": self.attached,
                "ik_ok": self.arm.ik_ok, **self.task.info()}

    # ------------------------------------------------------------------ low level
    def set_target(self, tcp_pose6, gripper_width: float) -> None:
        self.arm.set_target(tcp_pose6, gripper_width)

    def advance(self, dt: float) -> None:
        remaining = float(dt)
        while remaining > 1e-9:
            h = min(SUBSTEP, remaining)
            self._substep(h)
            remaining -= h
            self.time += h

    def _substep(self, h: float) -> None:
        arm = self.arm
        was_width = arm.width
        if self.attached is not None and arm.target_width > self.task.graspable_width(self.attached) + 0.004:
            name = self.attached
            self.attached = None
            arm.stop_width = 0.0
            self.task.on_release(name)
        arm.substep(h)
        if self.attached is None and arm.width < was_width:
            self._try_grasp(was_width)
        if self.attached is not None:
            T = arm.tcp() @ self._attach_offset
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, T[:3, :3].reshape(-1))
            self.set_body(self.attached, T[:3, 3], quat)
        self.task.update(h)
        self._sync()

    def _try_grasp(self, was_width: float) -> None:
        """Attach an object if the closing jaws just passed its width with its centre between them.

        The decision is made once per close, in the substep where the jaws pass the object's width
        (+2 mm); the object is held if its centre is then within `GRASP_TOLERANCE_XY` of the TCP axis
        and `GRASP_TOLERANCE_Z` of the TCP height. Each decision is logged in ``grasp_checks``: the
        control step, the nearest such object, its centre in the TCP frame (mm: across the jaws, i.e.
        the axis they close along; along the jaw faces; height) and what was held (None for a miss),
        so that a miss can be measured where it was decided rather than where the close was commanded
        (`trial_trace` reports both)."""
        T = self.arm.tcp()
        nearest = None
        for name, width in self.task.graspable().items():
            if not (self.arm.width <= width + 0.002 <= was_width + 1e-9):
                continue
            p = self.body_pos(name)
            d = np.linalg.inv(T)[:3, :3] @ (p - T[:3, 3])  # object centre in the TCP frame
            off_axis = float(np.hypot(d[0], d[1]))
            if nearest is None or off_axis < nearest[2]:
                nearest = (name, d, off_axis)
            if off_axis < GRASP_TOLERANCE_XY and abs(d[2]) < GRASP_TOLERANCE_Z:
                self.attached = name
                self.arm.stop_width = width
                self.arm.width = max(self.arm.width, width)
                Tobj = np.eye(4)
                Tobj[:3, 3] = p
                R = np.zeros(9)
                mujoco.mju_quat2Mat(R, self.body_quat(name))
                Tobj[:3, :3] = R.reshape(3, 3)
                self._attach_offset = np.linalg.inv(T) @ Tobj
                self.task.on_grasp(name)
                nearest = (name, d, off_axis)
                break
        if nearest is not None:
            self.grasp_checks.append({"step": self.step_count, "object": nearest[0],
                                      "offset_mm": (nearest[1] * 1000).round(1).tolist(), "held": self.attached})

    def _sync(self) -> None:
        d = self.data
        d.qpos[self._arm_qadr] = self.arm.q
        d.qpos[self._finger_qadr] = self.arm.width / 2.0
        mujoco.mj_kinematics(self.model, d)

    def observe(self) -> dict:
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.image_size, self.image_size)
        mujoco.mj_camlight(self.model, self.data)
        self._renderer.update_scene(self.data, camera=self._cam_id)
        rgb = self._renderer.render().copy()
        return {"rgb": {scene.CAMERA: rgb}, "proprio": self.proprio()}

    def proprio(self) -> np.ndarray:
        return np.concatenate([self.tcp_pose(), [self.gripper_width()]]).astype(np.float32)

    def tcp_pose(self) -> np.ndarray:
        return kin.matrix_to_pose(self.arm.tcp())

    def camera_uv(self, point) -> np.ndarray:
        """Where a world point appears in the wrist camera's image: (u, v) in [-1, 1] across the image
        (u right, v up) when in view; NaN behind the camera. Square images (fovy spans both axes)."""
        pos, rot = self.data.cam_xpos[self._cam_id], self.data.cam_xmat[self._cam_id].reshape(3, 3)
        v = rot.T @ (np.asarray(point, np.float64) - pos)  # camera frame: x right, y up, looking along -z
        if v[2] >= 0:
            return np.full(2, np.nan)
        f = 1.0 / np.tan(np.deg2rad(self.model.cam_fovy[self._cam_id]) / 2)
        return np.array([-f * v[0] / v[2], -f * v[1] / v[2]])

    def tcp_matrix(self) -> np.ndarray:
        return self.arm.tcp()

    def joint_positions(self) -> np.ndarray:
        return self.arm.q.copy()

    def joint_velocities(self) -> np.ndarray:
        return self.arm.qd.copy()

    def gripper_width(self) -> float:
        return float(self.arm.width)

    def status(self) -> tuple[int, int, bool, bool]:
        t = self.task
        return t.stage, t.completed, t.failed, t.done

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __del__(self):  # renderer holds a GL context
        try:
            self.close()
        except Exception:
            pass
