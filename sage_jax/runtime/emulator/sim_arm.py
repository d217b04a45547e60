"""Adapter: the simulator's task env (``sage_jax.sim``) as the emulated controller's arm.

The env API used: ``set_target(tcp_pose6, gripper_width)``, ``advance(dt)``, ``tcp_pose()``,
``joint_positions()``, ``joint_velocities()``, ``gripper_width()``, ``observe()``.
A UR digital output (default standard DO 0) drives the gripper: high = close.
"""

from __future__ import annotations

import threading

import numpy as np

from sage_jax.runtime.emulator import pose_math


class SimTaskArm:
    """Implements the emulator's ``Arm`` protocol over a simulator task env.

    Every call holds ``self.lock`` so other threads (e.g. a camera reading ``observe()``) can use
    the env between physics steps. The servo target is rate-limited here (max_linear_speed m/s,
    max_angular_speed rad/s) before it reaches the env.
    """

    def __init__(
        self,
        env,
        gripper_output: int = 0,
        open_width: float = 0.08,
        closed_width: float = 0.0,
        max_linear_speed: float = 1.0,
        max_angular_speed: float = 3.14,
    ):
        self.env = env
        self.gripper_output = int(gripper_output)
        self.open_width = float(open_width)
        self.closed_width = float(closed_width)
        self.max_linear_speed = float(max_linear_speed)
        self.max_angular_speed = float(max_angular_speed)
        self.lock = threading.RLock()
        with self.lock:
            self._commanded = np.asarray(env.tcp_pose(), dtype=float).reshape(6).copy()
        self._target = self._commanded.copy()
        self._width = self.open_width

    def set_servo_target(self, pose6) -> None:
        pose = np.asarray(pose6, dtype=float).reshape(6)
        if not np.all(np.isfinite(pose)):
            raise ValueError(f"non-finite servo target {pose.tolist()}")
        with self.lock:
            self._target = pose.copy()

    def advance(self, dt: float) -> None:
        with self.lock:
            self._commanded = pose_math.step_toward(
                self._commanded, self._target, self.max_linear_speed * dt, self.max_angular_speed * dt
            )
            self.env.set_target(self._commanded.copy(), self._width)
            self.env.advance(dt)

    def tcp_pose(self) -> np.ndarray:
        with self.lock:
            return np.asarray(self.env.tcp_pose(), dtype=float).reshape(6).copy()

    def joint_positions(self) -> np.ndarray:
        with self.lock:
            return np.asarray(self.env.joint_positions(), dtype=float).reshape(6).copy()

    def joint_velocities(self) -> np.ndarray:
        with self.lock:
            return np.asarray(self.env.joint_velocities(), dtype=float).reshape(6).copy()

    def stop(self) -> None:
        with self.lock:
            self._target = self._commanded.copy()

    def set_digital_out(self, index: int, level: bool) -> None:
        if int(index) == self.gripper_output:
            with self.lock:
                self._width = self.closed_width if level else self.open_width

    # Extras beyond the Arm protocol, for the runtime's simulated camera / tests.
    def gripper_width(self) -> float:
        with self.lock:
            return float(self.env.gripper_width())

    def observe(self) -> dict:
        with self.lock:
            return self.env.observe()


def make_task_arm(task: str, gripper_output: int = 0, **kwargs) -> SimTaskArm:
    """``SimTaskArm`` over ``sage_jax.sim.make_env(task)``; clear errors if the simulator is missing."""
    try:
        from sage_jax.sim import make_env  # the simulator package owns MuJoCo
    except ImportError as e:
        raise RuntimeError(
            f"emulated UR controller: --task {task!r} needs sage_jax.sim.make_env, which is not available ({e})"
        ) from e
    env = make_env(task)
    if hasattr(env, "reset"):
        env.reset()
    return SimTaskArm(env, gripper_output=gripper_output, **kwargs)
