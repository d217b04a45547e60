"""The ``ur5`` robot backend through ur_rtde (pinned: ``ur-rtde==1.6.5``). The only ur_rtde importer.

Facts this module relies on (``shared/reference/ur_rtde_runtime.md``):

* commands return False (they do not raise) on a protective or emergency stop or when the
  control script is not running, so every return value is checked;
* after a dropped connection ``servoL`` still returns True and ``isProgramRunning`` is stale, so
  ``isConnected()`` of both interfaces is checked every servo cycle;
* ``servoL`` does not check the pose: the safety layer has already made it finite and in-box;
* ``servoL``'s speed/acceleration are unused (but range-checked against joint limits); lookahead
  must be in [0.03, 0.2] and gain in [100, 2000];
* ``waitPeriod`` truncates the period to whole milliseconds (8 ms at 125 Hz, 2 ms at 500 Hz).
"""

from __future__ import annotations

import os
import threading
import time
from typing import Callable, Optional

import numpy as np

from sage_jax.runtime.backends.base import MonotonicPacer, RobotState, TaskStatus
from sage_jax.runtime.safety import RuntimeFault

UR_RTDE_VERSION = "1.6.5"
LOOKAHEAD_RANGE = (0.03, 0.2)
GAIN_RANGE = (100.0, 2000.0)


def check_servo_params(lookahead: float, gain: float, servo_frequency: float) -> None:
    """Range checks with the flag names, before anything connects."""
    if not LOOKAHEAD_RANGE[0] <= lookahead <= LOOKAHEAD_RANGE[1]:
        raise ValueError(f"--lookahead: {lookahead} s out of range [{LOOKAHEAD_RANGE[0]}, {LOOKAHEAD_RANGE[1]}] "
                         "(servoL lookahead_time)")
    if not GAIN_RANGE[0] <= gain <= GAIN_RANGE[1]:
        raise ValueError(f"--gain: {gain} out of range [{GAIN_RANGE[0]:g}, {GAIN_RANGE[1]:g}] (servoL gain)")
    if servo_frequency != 0 and not 0 < servo_frequency <= 500:
        raise ValueError(f"--servo_frequency: {servo_frequency} Hz out of range (0, 500] (0 = from the controller: "
                         "125 Hz CB3, 500 Hz e-Series)")


def _ur_rtde_interfaces(host: str, frequency: float, control: bool):
    import rtde_control
    import rtde_io
    import rtde_receive

    try:
        from importlib.metadata import version
        installed = version("ur_rtde")
    except Exception:  # metadata missing: trust the import
        installed = UR_RTDE_VERSION
    if installed != UR_RTDE_VERSION:
        raise RuntimeError(f"ur_rtde {installed} is installed, sage_jax is tested with {UR_RTDE_VERSION}: "
                           f"pip install ur-rtde=={UR_RTDE_VERSION}")
    r = rtde_receive.RTDEReceiveInterface(host, frequency)
    if not control:
        return None, r, None
    c = rtde_control.RTDEControlInterface(host, frequency)
    io = rtde_io.RTDEIOInterface(host)
    return c, r, io


# RTDEIOInterface objects whose disconnect failed (connection gone): ur_rtde 1.6.5's destructor then
# writes to the dead socket and throws, which aborts the process (std::terminate).  They are kept
# alive here; release_dead_interfaces() closes them once the controller is reachable again, and the
# CLI leaves with os._exit if any remain.
_DEAD_IO: list = []


def release_dead_interfaces() -> int:
    """Reconnect-and-disconnect the IO interfaces whose disconnect failed; returns how many remain."""
    for io in list(_DEAD_IO):
        try:
            if io.reconnect():
                io.disconnect()
            if not io.isConnected():
                _DEAD_IO.remove(io)
        except Exception:
            pass
    return len(_DEAD_IO)


def _thread_ids() -> set:
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()


def connect_interfaces(interfaces: Callable, host: str, frequency: float, control: bool, timeout: float):
    """``interfaces(host, frequency, control) -> (c, r, io)`` in a helper thread, bounded by ``timeout``;
    failures become RuntimeFault('connection_lost') naming --robot_ip. Returns (the interfaces, helper tid)."""
    box: dict = {}

    def build():
        try:
            box["ifaces"] = interfaces(host, frequency, control)
        except BaseException as e:  # noqa: BLE001 -- handed to the caller
            box["error"] = e

    th = threading.Thread(target=build, name="ur5-connect", daemon=True)
    th.start()
    th.join(timeout)
    if th.is_alive():
        raise RuntimeFault("connection_lost", f"--robot_ip {host}: ur_rtde did not connect within "
                                              f"{timeout:.0f} s (is the controller on and reachable?)")
    if "error" in box:
        e = box["error"]
        if isinstance(e, RuntimeError):
            raise RuntimeFault("connection_lost", f"--robot_ip {host}: could not connect through ur_rtde: {e}") from e
        raise e
    return box["ifaces"], th.native_id


class UR5Backend:
    """A UR arm through ur_rtde. ``interfaces(host, frequency, control) -> (c, r, io)`` is injectable."""

    name = "ur5"

    def __init__(self, host: str, *, servo_frequency: float = 0.0, lookahead: float = 0.1, gain: float = 300.0,
                 dry_run: bool = False, gripper_factory: Optional[Callable] = None, pacing: str = "rtde",
                 interfaces: Optional[Callable] = None, task_status: Optional[Callable] = None,
                 connect_timeout: float = 20.0, watchdog_hz: float = 10.0):
        check_servo_params(lookahead, gain, servo_frequency)
        if pacing not in ("rtde", "monotonic"):
            raise ValueError(f"--pacing: {pacing!r}, expected 'rtde' (initPeriod/waitPeriod) or 'monotonic'")
        self.host = host
        self.connect_timeout = float(connect_timeout)
        self.watchdog_hz = float(watchdog_hz)
        self.servo_frequency = float(servo_frequency)
        self.lookahead = float(lookahead)
        self.gain = float(gain)
        self.moves = not dry_run
        self.pacing = pacing
        self._gripper_factory = gripper_factory
        self._interfaces = interfaces or _ur_rtde_interfaces
        self._task_status = task_status
        self.c = self.r = self.io = None
        self.gripper = None
        self._pacer = None
        self._stopped = False
        self._shut = False
        self.stop_ack: Optional[bool] = None
        self.pacing_note = ""
        self.client_thread_ids: list[int] = []

    # ------------------------------------------------------------------ connection
    def connect(self) -> None:
        """Build the interfaces in a helper thread, so a controller that never answers cannot hang us."""
        freq = self.servo_frequency if self.servo_frequency > 0 else -1.0
        tids_before = _thread_ids()
        (self.c, self.r, self.io), helper_tid = connect_interfaces(self._interfaces, self.host, freq, self.moves,
                                                                   self.connect_timeout)
        # ur_rtde's own receive threads (C++), started by the constructors; --rt_priority raises them too
        self.client_thread_ids = sorted(_thread_ids() - tids_before - {helper_tid})
        if self.servo_frequency <= 0:
            self.servo_frequency = self._controller_frequency()
        self._pacer = MonotonicPacer(self.servo_frequency)
        period_ms = 1000.0 / self.servo_frequency
        if self.pacing == "rtde" and abs(period_ms - round(period_ms)) > 1e-6:
            # waitPeriod truncates to whole ms: 300 Hz would run at 333 Hz with servoL time 1/300
            self.pacing = "monotonic"
            self.pacing_note = (f"--servo_frequency {self.servo_frequency:g} Hz is not a whole number of ms; "
                                "ur_rtde waitPeriod would truncate it, so monotonic pacing is used")
        if self._gripper_factory is not None:
            self.gripper = self._gripper_factory(self.io, self.r)

    def _controller_frequency(self) -> float:
        """125 Hz on CB3, 500 Hz on e-Series: read from the servo step time the script reports."""
        if self.c is not None:
            try:
                step = float(self.c.getStepTime())
                if 0.001 <= step <= 0.01:
                    return 1.0 / step
            except Exception:
                pass
        return 125.0

    # ------------------------------------------------------------------ state and health
    def state(self) -> RobotState:
        pose = np.asarray(self.r.getActualTCPPose(), np.float64)
        width = float(self.gripper.width()) if self.gripper is not None else 0.0
        return RobotState(pose, width, time.monotonic())

    def check(self) -> None:
        r, c = self.r, self.c
        if not r.isConnected():
            raise RuntimeFault("connection_lost", f"{self.host}: RTDE receive interface lost its connection "
                                                  "(isConnected() is False)")
        if c is not None and not c.isConnected():
            raise RuntimeFault("connection_lost", f"{self.host}: RTDE control interface lost its connection "
                                                  "(isConnected() is False; servoL would still return True)")
        if r.isEmergencyStopped():
            raise RuntimeFault("emergency_stop", f"{self.host}: emergency stop is active; release it on the pendant "
                                                 "and inspect the scene before restarting")
        if r.isProtectiveStopped():
            raise RuntimeFault("protective_stop", f"{self.host}: protective stop; inspect its cause, then unlock it "
                                                  "on the pendant (or dashboard 'unlock protective stop') before restarting")
        if c is not None and not c.isProgramRunning():
            raise RuntimeFault("program_stopped", f"{self.host}: the ur_rtde control script is not running "
                                                  "(stopped from the pendant or replaced by another program)")

    def arm_watchdog(self) -> None:
        """setWatchdog(watchdog_hz): the control script stops itself if servo packages stop coming
        (e.g. the connection drops). Called right before streaming starts (not during warm-up)."""
        if self.c is None or not self.moves or self.watchdog_hz <= 0:
            return
        if not self.c.setWatchdog(self.watchdog_hz):
            self.check()
            raise RuntimeFault("command_failed", f"{self.host}: setWatchdog({self.watchdog_hz:g}) returned False")

    def refine_fault(self, fault: RuntimeFault, wait: float = 0.1) -> RuntimeFault:
        """After the stop: a more specific reason than 'script not running' / 'servoL returned False'.

        The control and receive interfaces have separate RTDE streams, so the control script can be
        seen stopped a few packages before the receive side shows the e-stop/protective-stop bit.
        """
        if fault.kind not in ("program_stopped", "command_failed") or self.r is None:
            return fault
        deadline = time.monotonic() + wait
        while True:
            try:
                if self.r.isConnected():
                    if self.r.isEmergencyStopped():
                        return RuntimeFault("emergency_stop", f"{self.host}: emergency stop is active; release it on "
                                                              "the pendant and inspect the scene before restarting")
                    if self.r.isProtectiveStopped():
                        return RuntimeFault("protective_stop", f"{self.host}: protective stop; inspect its cause, then "
                                                               "unlock it on the pendant before restarting")
            except RuntimeError:
                return fault
            if time.monotonic() >= deadline:
                return fault
            time.sleep(0.005)

    # ------------------------------------------------------------------ pacing
    def init_period(self):
        if self.pacing == "rtde" and self.c is not None:
            return self.c.initPeriod()
        return self._pacer.init_period()

    def wait_period(self, token, wake=None) -> None:
        if self.pacing == "rtde" and self.c is not None:
            self.c.waitPeriod(token)  # not interruptible; at most one servo period
        else:
            self._pacer.wait_period(token, wake)

    # ------------------------------------------------------------------ motion
    def servo(self, pose7) -> None:
        if not self.moves or self._stopped:
            return
        pose = [float(v) for v in pose7[:6]]
        try:
            ok = self.c.servoL(pose, 0.5, 0.5, 1.0 / self.servo_frequency, self.lookahead, self.gain)
            if not ok:
                self.check()  # a more specific reason if there is one
                raise RuntimeFault("command_failed", f"{self.host}: servoL returned False")
            if self.gripper is not None:
                self.gripper.command(float(pose7[6]))
        except RuntimeError as e:  # ur_rtde raises when the socket write fails (e.g. connection reset)
            raise RuntimeFault("connection_lost", f"{self.host}: ur_rtde raised {e!r} while streaming") from e

    def stop_motion(self) -> bool:
        if self._stopped:
            return bool(self.stop_ack)
        self._stopped = True
        if self.c is None:
            self.stop_ack = True
            return True
        try:
            if not self.c.isConnected():  # nothing can reach the controller; don't wait for it
                self.stop_ack = False
                return False
            self.stop_ack = bool(self.c.servoStop())
        except Exception:
            self.stop_ack = False
        return self.stop_ack

    def shutdown(self) -> list[str]:
        if self._shut:
            return []
        self._shut = True
        done = []
        if not self._stopped and self.c is not None:
            done.append(f"servoStop={self.stop_motion()}")
        connected = False
        try:
            connected = self.c is not None and self.c.isConnected()
        except Exception:
            pass
        if self.c is not None and not connected:
            done.append("stopScript skipped (control interface not connected)")
        for what, fn in (("stopScript", lambda: self.c.stopScript() if connected else None),
                         ("control.disconnect", lambda: self.c.disconnect()),
                         ("io.disconnect", lambda: self.io.disconnect()),
                         ("receive.disconnect", lambda: self.r.disconnect())):
            obj = {"stopScript": self.c, "control.disconnect": self.c, "io.disconnect": self.io,
                   "receive.disconnect": self.r}[what]
            if obj is None or (what == "stopScript" and not connected):
                continue
            try:
                res = fn()
                done.append(f"{what}={res}" if res is not None else what)
            except Exception as e:  # keep going: everything must be attempted
                done.append(f"{what} failed: {e}")
                if what == "io.disconnect":
                    _DEAD_IO.append(self.io)
        return done

    def task_status(self) -> Optional[TaskStatus]:
        return self._task_status() if self._task_status is not None else None
