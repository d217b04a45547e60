"""What the servo and policy loops need from a robot."""

from __future__ import annotations

import dataclasses
import time
from typing import Optional, Protocol

import numpy as np


@dataclasses.dataclass(frozen=True)
class RobotState:
    tcp_pose: np.ndarray  # float64 [6]: xyz (m), axis-angle (rad), base frame
    gripper_width: float  # m
    timestamp: float  # time.monotonic() when read

    def proprio(self) -> np.ndarray:
        """float32 [7] in the dataset layout: xyz, axis-angle, gripper width."""
        return np.concatenate([self.tcp_pose, [self.gripper_width]]).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class TaskStatus:
    stage: int
    stages_completed: int
    failed: bool
    done: bool


class RobotBackend(Protocol):
    name: str
    servo_frequency: float  # Hz at which servo() is streamed
    moves: bool  # False in dry-run: servo() never reaches the arm

    def connect(self) -> None: ...

    def state(self) -> RobotState: ...

    def check(self) -> None:
        """Raise RuntimeFault if the arm cannot be commanded (disconnected, stopped, ...)."""

    def init_period(self): ...

    def wait_period(self, token, wake=None) -> None: ...

    def servo(self, pose7: np.ndarray) -> None:
        """Stream one target (pose [6] + gripper width); raise RuntimeFault if refused."""

    def stop_motion(self) -> bool:
        """servoStop: decelerate and hold. Returns whether the controller acknowledged it."""

    def shutdown(self) -> list[str]:
        """stopScript and disconnect everything; idempotent; never raises. Returns what was done."""

    def task_status(self) -> Optional[TaskStatus]: ...


class MonotonicPacer:
    """initPeriod/waitPeriod on time.monotonic: sleep to 0.4 ms before the deadline, then spin."""

    def __init__(self, frequency: float):
        self.period = 1.0 / float(frequency)

    def init_period(self) -> float:
        return time.monotonic()

    def wait_period(self, t0: float, wake=None) -> None:
        """Return at ``t0 + period``, or as soon as the ``wake`` event (if any) is set."""
        deadline = t0 + self.period
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            if remaining > 0.0004:
                if wake is not None:
                    if wake.wait(remaining - 0.0003):
                        return
                else:
                    time.sleep(remaining - 0.0003)
            elif wake is not None and wake.is_set():
                return
