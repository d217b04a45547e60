"""Shared stop state between the policy loop, the servo loop and the signal handlers.

The first fault (or finish) wins.  The servo thread looks at it every cycle and sends
``servoStop`` itself, so the arm stops within one servo period of any fault raised anywhere.
The servo thread also runs the watchdogs that must not depend on a busy thread: the camera
frame age and the time the current inference step has been running.
"""

from __future__ import annotations

import threading
import time
from typing import Optional

from sage_jax.runtime.safety import RuntimeFault


class Supervisor:
    def __init__(self, *, max_frame_age: float = float("inf"), inference_budget: float = float("inf")):
        self.max_frame_age = float(max_frame_age)
        self.inference_budget = float(inference_budget)
        self._lock = threading.Lock()
        self.fault: Optional[RuntimeFault] = None
        self.fault_time: Optional[float] = None
        self.finish_reason: Optional[str] = None
        self.finished = threading.Event()  # set on fault or finish
        self._inference_start: Optional[float] = None
        self.camera = None
        self._stop_listeners: list = []

    def add_stop_listener(self, fn) -> None:
        """``fn()`` is called (in the raising thread) by the first fault or finish, e.g. to tell a servo
        loop in another process at once; called immediately if that already happened."""
        self._stop_listeners.append(fn)
        if self.finished.is_set():
            fn()

    def _notify(self) -> None:
        for fn in list(self._stop_listeners):
            try:
                fn()
            except Exception:  # a listener must not turn a stop into a crash
                pass

    # -- stop requests
    def raise_fault(self, fault: RuntimeFault, when: Optional[float] = None) -> bool:
        with self._lock:
            if self.finished.is_set():
                return False
            self.fault = fault
            self.fault_time = time.monotonic() if when is None else when
            self.finished.set()
        self._notify()
        return True

    def refine_fault(self, fault: RuntimeFault) -> None:
        """Replace the recorded fault by a more specific one (same moment); only if one is recorded."""
        with self._lock:
            if self.fault is not None:
                self.fault = fault

    def finish(self, reason: str) -> bool:
        with self._lock:
            if self.finished.is_set():
                return False
            self.finish_reason = reason
            self.fault_time = time.monotonic()
            self.finished.set()
        self._notify()
        return True

    @property
    def stopping(self) -> bool:
        return self.finished.is_set()

    # -- inference watchdog
    def inference_started(self) -> None:
        self._inference_start = time.monotonic()

    def inference_ended(self) -> float:
        t0, self._inference_start = self._inference_start, None
        return time.monotonic() - t0 if t0 is not None else 0.0

    def watch(self, now: float) -> None:
        """Called by the servo thread every cycle; raises the fault it finds."""
        check_inference_time(now, self._inference_start, self.inference_budget)
        cam = self.camera
        if cam is not None:
            check_camera_error(cam)
            check_frame_age(cam.name, cam.age(now), self.max_frame_age)


# The watchdogs, shared by this supervisor and the servo process's (servo_process.SharedSupervisor).
def check_inference_time(now: float, started: Optional[float], budget: float) -> None:
    """inference_over_budget if the policy step that began at ``started`` (None: none running) is over budget."""
    if started is not None and now - started > budget:
        raise RuntimeFault("inference_over_budget", f"policy step running for {1e3 * (now - started):.0f} ms, over "
                                                    f"the budget of {1e3 * budget:.0f} ms (--inference_budget)")


def check_camera_error(cam) -> None:
    if cam.error is not None:
        raise RuntimeFault("camera_stale", f"{cam.name}: capture failed: {cam.error}")


def check_frame_age(name: str, age: float, max_age: float) -> None:
    if age > max_age:
        raise RuntimeFault("camera_stale", f"{name}: newest frame is {1e3 * age:.0f} ms old, over "
                                           f"--max_frame_age {1e3 * max_age:.0f} ms")
