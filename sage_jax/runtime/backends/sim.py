"""The ``sim`` robot backend: the same interface as ``ur5`` over a simulated task env.

The env must offer ``set_target(tcp_pose6, gripper_width)``, ``advance(dt)``, ``observe()``,
``tcp_pose()``, ``gripper_width()`` and ``status()`` (see ``sage_jax.sim``).  Each ``servo()`` call
sets the target and advances the physics by one servo period, so the simulated arm runs in real
time, paced like the real controller.  ``lock`` serialises the env between the servo thread and the
camera thread that renders it.
"""

from __future__ import annotations

import threading
import time
from typing import Optional

import numpy as np

from sage_jax.runtime.backends.base import MonotonicPacer, RobotState, TaskStatus
from sage_jax.runtime.safety import RuntimeFault


class SimBackend:
    name = "sim"

    def __init__(self, env, *, servo_frequency: float = 125.0, dry_run: bool = False):
        if not 0 < servo_frequency <= 1000:
            raise ValueError(f"--servo_frequency: {servo_frequency} Hz out of range (0, 1000] for the sim backend")
        self.env = env
        self.servo_frequency = float(servo_frequency)
        self.moves = not dry_run
        self.lock = threading.RLock()
        self._pacer = MonotonicPacer(servo_frequency)
        self._connected = False
        self._stopped = False
        self.events: list[tuple[float, str]] = []  # (monotonic time, what)

    def connect(self) -> None:
        self._connected = True

    def state(self) -> RobotState:
        with self.lock:
            pose = np.asarray(self.env.tcp_pose(), np.float64)
            width = float(self.env.gripper_width())
        return RobotState(pose, width, time.monotonic())

    def check(self) -> None:
        if not self._connected:
            raise RuntimeFault("connection_lost", "sim backend: not connected")

    def init_period(self):
        return self._pacer.init_period()

    def wait_period(self, token, wake=None) -> None:
        self._pacer.wait_period(token, wake)

    def servo(self, pose7) -> None:
        if not self.moves or self._stopped:
            return
        pose7 = np.asarray(pose7, np.float64)
        with self.lock:
            self.env.set_target(pose7[:6], float(pose7[6]))
            self.env.advance(1.0 / self.servo_frequency)

    def stop_motion(self) -> bool:
        self._stopped = True
        self.events.append((time.monotonic(), "servoStop"))
        return True

    def shutdown(self) -> list[str]:
        done = []
        if not self._stopped:
            self.stop_motion()
            done.append("servoStop")
        if self._connected:
            self._connected = False
            self.events.append((time.monotonic(), "disconnect"))
            done.append("disconnect")
        return done

    def task_status(self) -> Optional[TaskStatus]:
        with self.lock:
            stage, completed, failed, done = self.env.status()
        return TaskStatus(int(stage), int(completed), bool(failed), bool(done))

    def reset_episode(self, seed=None) -> np.ndarray:
        """Reset the scene for the next episode; returns the new pose [7] to hold."""
        with self.lock:
            self.env.reset(seed=seed)
            return np.concatenate([np.asarray(self.env.tcp_pose(), np.float64), [float(self.env.gripper_width())]])

    def observe(self) -> dict:
        with self.lock:
            return self.env.observe()
