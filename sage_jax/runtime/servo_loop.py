"""The servo loop: its own thread, streaming interpolated, safety-checked targets at the controller rate.

Each cycle (``init_period`` .. ``wait_period``): check the supervisor (faults from other threads,
signals, camera age, inference time), check the backend's health (connection, protective and
emergency stop, script running), evaluate the trajectory one period ahead, make it safe (finite,
in the workspace box, speed-capped step) and ``servo()`` it.  On any fault, or when asked to
finish, it calls ``stop_motion()`` (servoStop) from this thread, records when, and exits.
"""

from __future__ import annotations

import os
import threading
import time
import traceback
from typing import Optional

import numpy as np

from sage_jax.runtime import safety
from sage_jax.runtime.interpolation import PoseTrajectory
from sage_jax.runtime.safety import RuntimeFault, SafetyLimits
from sage_jax.runtime.supervisor import Supervisor


class ServoLoop:
    def __init__(self, backend, limits: SafetyLimits, supervisor: Supervisor, *, max_cycles_logged: int = 200_000,
                 rt_priority: int = 0):
        self.backend = backend
        self.limits = limits
        self.supervisor = supervisor
        self.dt = 1.0 / backend.servo_frequency
        self._lock = threading.Lock()
        self._traj: Optional[PoseTrajectory] = None
        self._thread: Optional[threading.Thread] = None
        self.cycle_starts = np.zeros(max_cycles_logged)
        # per cycle: seconds in the health checks (backend.check) and in backend.servo (servoL)
        self.cycle_check_s = np.zeros(max_cycles_logged)
        self.cycle_servo_s = np.zeros(max_cycles_logged)
        self.n_cycles = 0
        self.last_target: Optional[np.ndarray] = None
        self.stop_requested_at: Optional[float] = None  # when the servo thread saw the stop
        self.stop_sent_at: Optional[float] = None  # just before servoStop
        self.stop_returned_at: Optional[float] = None
        self.stop_ack: Optional[bool] = None
        self.error_trace: Optional[str] = None
        self.rt_priority = int(rt_priority)
        self.rt_status = "off"

    # ------------------------------------------------------------------ policy-side API
    def schedule(self, times, poses) -> None:
        """Replace the unexecuted tail of the trajectory by these waypoints (monotonic times, poses [N, 7])."""
        poses = np.asarray(poses, np.float64)
        safe = [safety.clamp_to_workspace(p, self.limits, f"action {i} of the new chunk") for i, p in enumerate(poses)]
        now = time.monotonic()
        with self._lock:
            self._traj = self._traj.replace_tail(times, safe, now + self.dt, self.limits.max_pos_speed,
                                                 self.limits.max_rot_speed)

    def rehome(self, pose7) -> None:
        """Hold ``pose7`` from now on (after the scene was reset under the arm, e.g. a new sim episode)."""
        pose7 = safety.check_finite(pose7, "rehome pose")
        with self._lock:
            self._traj = PoseTrajectory.hold(pose7, time.monotonic())
            self.last_target = pose7

    def target_at(self, t: float) -> np.ndarray:
        with self._lock:
            return self._traj(t)

    # ------------------------------------------------------------------ thread
    def start(self, initial_pose7) -> None:
        initial = safety.check_finite(initial_pose7, "initial robot state")
        arm_watchdog = getattr(self.backend, "arm_watchdog", None)
        if arm_watchdog is not None:
            arm_watchdog()
        self._traj = PoseTrajectory.hold(initial, time.monotonic())
        self.last_target = initial
        self._thread = threading.Thread(target=self._run, name="servo-loop", daemon=True)
        self._thread.start()

    def join(self, timeout: Optional[float] = None) -> bool:
        if self._thread is None:
            return True
        self._thread.join(timeout)
        return not self._thread.is_alive()

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _set_rt_priority(self) -> None:
        """SCHED_FIFO for this thread and the backend's client I/O threads (Linux; needs root or
        CAP_SYS_NICE). Failure is not fatal (rt_status says what happened)."""
        if self.rt_priority <= 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rt_priority))
            self.rt_status = f"SCHED_FIFO {self.rt_priority}"
        except (AttributeError, OSError) as e:
            self.rt_status = f"not set ({e})"
            return
        # the robot client's own I/O threads (ur_rtde's receive threads): servoL waits on them
        for tid in getattr(self.backend, "client_thread_ids", []):
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(self.rt_priority))
            except OSError:
                pass

    def _run(self) -> None:
        backend, sup, dt = self.backend, self.supervisor, self.dt
        self._set_rt_priority()
        try:
            while True:
                t0 = backend.init_period()
                now = time.monotonic()
                if self.n_cycles < len(self.cycle_starts):
                    self.cycle_starts[self.n_cycles] = now
                self.n_cycles += 1
                if sup.stopping:
                    break
                try:
                    sup.watch(now)
                    backend.check()
                    t_checked = time.monotonic()
                    with self._lock:
                        target = self._traj(now + dt)
                    target = safety.clamp_to_workspace(target, self.limits, "servo target")
                    target = safety.clamp_step(self.last_target, target, dt, self.limits)
                    t_servo = time.monotonic()
                    backend.servo(target)
                    self.last_target = target
                    i = self.n_cycles - 1
                    if i < len(self.cycle_starts):
                        self.cycle_check_s[i] = t_checked - now
                        self.cycle_servo_s[i] = time.monotonic() - t_servo
                except RuntimeFault as f:
                    sup.raise_fault(f)
                    break
                backend.wait_period(t0, sup.finished)
        except BaseException as e:  # an exception in this thread is a fault too
            self.error_trace = traceback.format_exc()
            sup.raise_fault(RuntimeFault("exception", f"servo loop: {type(e).__name__}: {e}"))
        finally:
            self._stop()

    def _stop(self) -> None:
        self.stop_requested_at = time.monotonic()
        self.stop_sent_at = time.monotonic()
        try:
            self.stop_ack = self.backend.stop_motion()
        except Exception as e:
            self.stop_ack = False
            self.error_trace = (self.error_trace or "") + f"\nservoStop raised {e!r}"
        self.stop_returned_at = time.monotonic()
        refine = getattr(self.backend, "refine_fault", None)
        fault = self.supervisor.fault
        if refine is not None and fault is not None:
            try:
                self.supervisor.refine_fault(refine(fault))
            except Exception:
                pass

    def cycle_times(self) -> dict:
        """Seconds per cycle spent in the health checks and in servo(), for the benchmark."""
        n = min(self.n_cycles, len(self.cycle_starts))
        return {"check": self.cycle_check_s[:n].copy(), "servo": self.cycle_servo_s[:n].copy()}

    def periods(self) -> np.ndarray:
        n = min(self.n_cycles, len(self.cycle_starts))
        return np.diff(self.cycle_starts[:n])
