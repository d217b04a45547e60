"""The arm the emulated controller drives, and a self-contained kinematic implementation.

The controller calls these methods from its physics thread only (one caller at a time):

* ``set_servo_target(pose6)`` – desired TCP pose ``[x, y, z, rx, ry, rz]`` (base frame, metres,
  axis-angle), the result of servoL / moveL interpolation / stop.
* ``advance(dt)`` – step the arm's physics by dt seconds (the controller period).
* ``tcp_pose()``, ``joint_positions()``, ``joint_velocities()`` – state read back over RTDE.
* ``stop()`` – hold the current pose (servoStop, protective stop, e-stop, program end).
* ``set_digital_out(index, level)`` – a controller digital output changed (0–7 standard,
  8–15 configurable, 16–17 tool), e.g. to drive a gripper.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from sage_jax.runtime.emulator import kinematics as kin
from sage_jax.runtime.emulator import pose_math


@runtime_checkable
class Arm(Protocol):
    def set_servo_target(self, pose6) -> None: ...

    def advance(self, dt: float) -> None: ...

    def tcp_pose(self) -> np.ndarray: ...

    def joint_positions(self) -> np.ndarray: ...

    def joint_velocities(self) -> np.ndarray: ...

    def stop(self) -> None: ...

    def set_digital_out(self, index: int, level: bool) -> None: ...


class KinematicArm:
    """TCP follows the servo target with a speed cap; joints come from IK near the previous joints.

    Kinematics: ``sage_jax.sim.ur5_kinematics`` when present, else the built-in UR5 DH model
    (see ``kinematics.py``). If IK does not converge (out of reach, singular) the joints keep their
    last solution; ``ik_ok`` reports it.
    """

    def __init__(
        self,
        q0=None,
        max_linear_speed: float = 3.0,
        max_angular_speed: float = 3.14,
        kinematics: kin.Kinematics | None = None,
    ):
        self.kinematics = kinematics or kin.load_kinematics()
        self._q = np.array(kin.HOME_Q if q0 is None else q0, dtype=float)
        self._qd = np.zeros(6)
        self._pose = self.kinematics.fk(self._q)
        self._target = self._pose.copy()
        self.max_linear_speed = float(max_linear_speed)
        self.max_angular_speed = float(max_angular_speed)
        self.digital_out = [False] * 18
        self.ik_ok = True

    def set_servo_target(self, pose6) -> None:
        pose = np.asarray(pose6, dtype=float).reshape(6)
        if not np.all(np.isfinite(pose)):
            raise ValueError(f"non-finite servo target {pose.tolist()}")
        self._target = pose.copy()

    def advance(self, dt: float) -> None:
        new_pose = pose_math.step_toward(self._pose, self._target, self.max_linear_speed * dt, self.max_angular_speed * dt)
        if np.array_equal(new_pose, self._pose):
            self._qd = np.zeros(6)
            return
        q, ok = self.kinematics.ik(new_pose, self._q)
        self.ik_ok = ok
        if ok:
            self._qd = (q - self._q) / dt if dt > 0 else np.zeros(6)
            self._q = q
        self._pose = new_pose

    def tcp_pose(self) -> np.ndarray:
        return self._pose.copy()

    def joint_positions(self) -> np.ndarray:
        return self._q.copy()

    def joint_velocities(self) -> np.ndarray:
        return self._qd.copy()

    def stop(self) -> None:
        self._target = self._pose.copy()

    def set_digital_out(self, index: int, level: bool) -> None:
        if 0 <= index < len(self.digital_out):
            self.digital_out[index] = bool(level)
