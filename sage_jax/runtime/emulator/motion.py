"""Motion generators for moveL / moveJ: a trapezoidal profile along the path, one step per tick."""

from __future__ import annotations

import numpy as np

from sage_jax.runtime.emulator import pose_math

# For a moveL that is mostly rotation: 1 rad of rotation counts as this many metres of path.
ROTATION_METRES_PER_RAD = 0.2
POS_TOL_M = 1e-3
ROT_TOL_RAD = 1e-2
SETTLE_TIMEOUT_S = 2.0


class _Profile:
    """Trapezoidal (accelerate, cruise, decelerate) progress along a path of length ``length``."""

    def __init__(self, length: float, speed: float, accel: float):
        self.length = max(0.0, float(length))
        self.speed = max(1e-6, float(speed))
        self.accel = max(1e-6, float(accel))
        self.s = 0.0
        self.v = 0.0

    def step(self, dt: float) -> float:
        """Advance; returns the fraction of the path covered (1.0 when finished)."""
        if self.length <= 0.0:
            return 1.0
        remaining = self.length - self.s
        if self.v * self.v / (2.0 * self.accel) >= remaining:
            self.v = max(self.v - self.accel * dt, 0.02 * self.speed)
        else:
            self.v = min(self.v + self.accel * dt, self.speed)
        self.s = min(self.length, self.s + self.v * dt)
        return self.s / self.length

    @property
    def finished(self) -> bool:
        return self.s >= self.length


class LinearMotion:
    """moveL: straight line in position, slerp in orientation; ``step`` returns True when the arm
    has arrived (or the settle timeout after the profile ended has passed)."""

    def __init__(self, set_target, get_pose, goal, speed: float, accel: float):
        self._set_target, self._get_pose = set_target, get_pose
        self.start = np.asarray(get_pose(), dtype=float)
        self.goal = np.asarray(goal, dtype=float)
        d_lin, d_rot = pose_math.distance(self.start, self.goal)
        self._profile = _Profile(max(d_lin, d_rot * ROTATION_METRES_PER_RAD), speed, accel)
        self._settle = 0.0

    def step(self, dt: float) -> bool:
        if not self._profile.finished:
            f = self._profile.step(dt)
            self._set_target(pose_math.interpolate(self.start, self.goal, f))
            return False
        self._set_target(self.goal)
        self._settle += dt
        d_lin, d_rot = pose_math.distance(self._get_pose(), self.goal)
        return (d_lin < POS_TOL_M and d_rot < ROT_TOL_RAD) or self._settle > SETTLE_TIMEOUT_S


class JointMotion:
    """moveJ: linear in joint space (trapezoid on the largest joint distance), TCP target from FK."""

    def __init__(self, set_target, get_pose, fk, q_start, q_goal, speed: float, accel: float):
        self._set_target, self._get_pose, self._fk = set_target, get_pose, fk
        self.q_start = np.asarray(q_start, dtype=float)
        self.q_goal = np.asarray(q_goal, dtype=float)
        self.goal = fk(self.q_goal)
        self._profile = _Profile(float(np.max(np.abs(self.q_goal - self.q_start))), speed, accel)
        self._settle = 0.0

    def step(self, dt: float) -> bool:
        if not self._profile.finished:
            f = self._profile.step(dt)
            self._set_target(self._fk(self.q_start + f * (self.q_goal - self.q_start)))
            return False
        self._set_target(self.goal)
        self._settle += dt
        d_lin, d_rot = pose_math.distance(self._get_pose(), self.goal)
        return (d_lin < POS_TOL_M and d_rot < ROT_TOL_RAD) or self._settle > SETTLE_TIMEOUT_S
