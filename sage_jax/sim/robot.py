"""The simulated arm's controller: tracks a persistent TCP pose + gripper width target.

Operational-space tracking, kinematic: a TCP set-point moves toward the target at capped
linear and angular speeds, and damped-least-squares IK (warm-started from the current
joints) turns it into joint angles. Numpy only; `sage_jax.sim.env` writes the joints into
MuJoCo. The gripper width moves toward its target at a capped speed and stops at
``stop_width`` (the width of a held object).
"""

from __future__ import annotations

import numpy as np

from sage_jax.sim import ur5_kinematics as kin

MAX_LINEAR_SPEED = 0.6  # m/s
MAX_ANGULAR_SPEED = 2.0  # rad/s
GRIPPER_SPEED = 0.3  # m/s (width)
MIN_TCP_Z = 0.004  # fingertips stay above the table top (z = 0)
WORKSPACE_RADIUS = 0.82  # from the shoulder; targets beyond are pulled in


def _axis_step(rv: np.ndarray, max_angle: float) -> np.ndarray:
    angle = float(np.linalg.norm(rv))
    return rv if angle <= max_angle else rv * (max_angle / angle)


class ArmController:
    def __init__(self, max_width: float, q0=kin.HOME_Q):
        self.max_width = float(max_width)
        self.reset(q0)

    def reset(self, q0=kin.HOME_Q, width: float | None = None) -> None:
        self.q = np.array(q0, np.float64)
        self.qd = np.zeros(6)
        T = kin.forward(self.q)
        self.setpoint = T.copy()
        self.target = T.copy()
        self.width = self.max_width if width is None else float(width)
        self.target_width = self.width
        self.stop_width = 0.0
        self.ik_ok = True

    def set_target(self, pose6, width: float) -> None:
        pose6 = np.asarray(pose6, np.float64)
        if pose6.shape != (6,) or not np.all(np.isfinite(pose6)) or not np.isfinite(width):
            raise ValueError(f"set_target: expected a finite TCP pose [6] and width, got {pose6!r}, {width!r}")
        T = kin.pose_to_matrix(pose6)
        p = T[:3, 3]
        p[2] = max(p[2], MIN_TCP_Z)
        shoulder = np.array([0.0, 0.0, kin.D[0]])
        r = np.linalg.norm(p - shoulder)
        if r > WORKSPACE_RADIUS:
            p[:] = shoulder + (p - shoulder) * (WORKSPACE_RADIUS / r)
        self.target = T
        self.target_width = float(np.clip(width, 0.0, self.max_width))

    def substep(self, dt: float) -> None:
        """Advance the set-point, the joints and the gripper by dt seconds."""
        sp = self.setpoint
        dp = self.target[:3, 3] - sp[:3, 3]
        dist = float(np.linalg.norm(dp))
        max_d = MAX_LINEAR_SPEED * dt
        if dist > max_d:
            dp *= max_d / dist
        sp[:3, 3] += dp
        rv = _axis_step(kin.rotation_error(self.target[:3, :3], sp[:3, :3]), MAX_ANGULAR_SPEED * dt)
        sp[:3, :3] = kin.matrix_from_rotvec(rv) @ sp[:3, :3]
        q_new, ok = kin.inverse(sp, self.q, iters=12)
        self.ik_ok = ok
        if ok:
            self.qd = (q_new - self.q) / max(dt, 1e-9)
            self.q = q_new
        else:  # unreachable: hold the joints, pull the set-point back to where the arm is
            self.qd[:] = 0.0
            self.setpoint = kin.forward(self.q)
        dw = self.target_width - self.width
        max_w = GRIPPER_SPEED * dt
        self.width += float(np.clip(dw, -max_w, max_w))
        self.width = float(np.clip(self.width, self.stop_width, self.max_width))

    def tcp(self) -> np.ndarray:
        return kin.forward(self.q)
