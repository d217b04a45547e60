"""The ur5 servo loop in its own process, so nothing in the policy process (the GIL held by JAX
dispatch, camera decoding, Python work of any thread) can delay a servo cycle.

    policy process (runner, policy loop, camera)          servo process (python -m sage_jax.runtime.servo_process)
    ------------------------------------------            ------------------------------------------------------
    UR5ProcessBackend.state()  <- its own RTDEReceive      UR5Backend: RTDEControl + RTDEReceive + RTDEIO (gripper)
    ServoProcess.schedule()    -- JSON line on stdin -->   ServoLoop thread (the same class as in-process), SCHED_FIFO
    Supervisor stop listener   -- shared page: stop=1 -->  SharedSupervisor.stopping / watch():
    relay thread               -- shared page: frame time, inference start, budgets --> camera age, inference time
    fault reader thread        <-- JSON line on stdout --  fault (kind, message, time), stop timings, servo periods

The shared page is a small memory-mapped file of float64 slots (no locks: each slot has one writer).
CLOCK_MONOTONIC is system-wide, so times cross the boundary unchanged. If the policy process dies
(stdin reaches EOF), the servo process stops the arm, stops the script and disconnects by itself.
Messages are JSON lines; nothing is pickled.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from typing import Optional

import numpy as np

from sage_jax.runtime.backends.base import RobotState
from sage_jax.runtime import safety
from sage_jax.runtime.safety import RuntimeFault, SafetyLimits
from sage_jax.runtime.supervisor import Supervisor, check_camera_error, check_frame_age, check_inference_time

# slots of the shared page
STOP, INFERENCE_START, INFERENCE_BUDGET, FRAME_TIME, MAX_FRAME_AGE = range(5)
PAGE_SLOTS = 16
START_TIMEOUT_S = 40.0
RELAY_PERIOD_S = 0.001
# The servo process gives its backend's shutdown (servoStop, stopScript, the disconnects) this long. ur_rtde's
# disconnect can block for good once the controller has gone (it sits in its reconnect loop), and with the
# policy process gone too nothing would ever kill the servo process. It is under the policy process's own
# 15 s wait, so that one still gets the shutdown report.
SHUTDOWN_DEADLINE_S = 10.0


def _page(path: str, create: bool) -> np.memmap:
    mode = "w+" if create else "r+"
    page = np.memmap(path, dtype=np.float64, mode=mode, shape=(PAGE_SLOTS,))
    if create:
        page[:] = np.nan
        page[STOP] = 0.0
    return page


# =============================================================================================
# servo-process side
class SharedSupervisor(Supervisor):
    """The servo process's supervisor: stops when the policy process says so (shared STOP slot),
    and runs the camera-age and inference-time watchdogs on the times the policy process mirrors."""

    def __init__(self, page: np.memmap):
        super().__init__()
        self.page = page

    @property
    def stopping(self) -> bool:
        if not self.finished.is_set() and self.page[STOP] != 0.0:
            self.finish("stop requested by the policy process")
        return self.finished.is_set()

    def watch(self, now: float) -> None:
        """The policy process's watchdog inputs, read from the page (NaN: not set / not watched)."""
        p = self.page
        t0, budget = float(p[INFERENCE_START]), float(p[INFERENCE_BUDGET])
        if math.isfinite(budget):
            check_inference_time(now, t0 if math.isfinite(t0) else None, budget)
        ft, max_age = float(p[FRAME_TIME]), float(p[MAX_FRAME_AGE])
        if math.isfinite(ft) and math.isfinite(max_age):
            check_frame_age("camera", now - ft, max_age)


def shutdown_within(backend, seconds: float) -> tuple[list, bool]:
    """``backend.shutdown()`` with a deadline: (what it did, whether it finished). Past the deadline the
    shutdown thread is abandoned (it is a daemon) and the report says so; the servo stop comes first in
    every backend's shutdown, so what is left hanging is a disconnect."""
    out: dict = {}

    def run():
        try:
            out["done"] = backend.shutdown()
        except Exception as e:  # noqa: BLE001
            out["done"] = [f"shutdown failed: {type(e).__name__}: {e}"]

    t = threading.Thread(target=run, name="servo-shutdown", daemon=True)
    t.start()
    t.join(seconds)
    if t.is_alive():
        return [f"backend shutdown unfinished after {seconds:g} s (abandoned: ur_rtde's disconnect can block "
                f"when the controller has gone)"], False
    return list(out.get("done") or []), True


def _child_main(argv) -> int:
    from sage_jax.runtime.backends.ur5 import UR5Backend, release_dead_interfaces
    from sage_jax.runtime.gripper import DigitalOutputGripper
    from sage_jax.runtime.servo_loop import ServoLoop

    import faulthandler
    import signal

    faulthandler.register(signal.SIGUSR1)  # kill -USR1 <pid>: every thread's stack on stderr
    out = os.fdopen(os.dup(1), "w", buffering=1)  # private channel; stray prints go to stderr
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    args = json.loads(argv[1])
    rt = int(args.get("rt_priority", 0))
    if rt > 0:
        # Every thread of this process, not only the servo thread: they share one GIL, and a normal-priority
        # thread holding it while preempted by the policy process's work would stall the servo thread
        # (priority inversion). Threads created from here on inherit the policy.
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt))
        except (AttributeError, OSError) as e:
            print(f"servo process: SCHED_FIFO {rt} not set ({e}); running at normal priority", file=sys.stderr)
    page = _page(args["page"], create=False)
    write_lock = threading.Lock()

    def send(**msg):
        """To the policy process; if it is gone, keep going (the arm still has to be stopped and released)."""
        with write_lock:
            try:
                out.write(json.dumps(msg) + "\n")
                out.flush()
            except (BrokenPipeError, OSError, ValueError):
                pass

    g = args.get("gripper")

    def gripper(io, r):
        return DigitalOutputGripper(io, r, **g)

    backend = UR5Backend(args["host"], gripper_factory=gripper if g else None, **args["backend"])
    try:
        backend.connect()
        backend.state()  # the controller answers
    except RuntimeFault as f:
        send(ev="connect_failed", kind=f.kind, message=f.message)
        if not shutdown_within(backend, SHUTDOWN_DEADLINE_S)[1]:
            os._exit(3)
        return 3
    except Exception as e:  # noqa: BLE001
        send(ev="connect_failed", kind="exception", message=f"{type(e).__name__}: {e}")
        if not shutdown_within(backend, SHUTDOWN_DEADLINE_S)[1]:
            os._exit(3)
        return 3
    send(ev="connected", servo_frequency=backend.servo_frequency, pacing_note=backend.pacing_note)

    sup = SharedSupervisor(page)
    limits = SafetyLimits(**args["limits"])
    servo = ServoLoop(backend, limits, sup, rt_priority=int(args.get("rt_priority", 0)))
    shutdown_requested = threading.Event()
    started = threading.Event()

    def reader():
        """Commands from the policy process; EOF (it died or closed us) is a stop."""
        for line in sys.stdin:
            try:
                msg = json.loads(line)
            except json.JSONDecodeError:
                continue
            op = msg.get("op")
            try:
                if op == "start":
                    servo.start(np.asarray(msg["pose"], np.float64))
                    started.set()
                elif op == "schedule":
                    servo.schedule(msg["times"], np.asarray(msg["poses"], np.float64))
                elif op == "rehome":
                    servo.rehome(np.asarray(msg["pose"], np.float64))
                elif op == "shutdown":
                    break
            except RuntimeFault as f:
                sup.raise_fault(f)
            except Exception as e:  # noqa: BLE001
                sup.raise_fault(RuntimeFault("exception", f"servo process: {op}: {type(e).__name__}: {e}"))
        if not sup.finished.is_set():
            sup.raise_fault(RuntimeFault("exception", "servo process: the policy process went away; stopping the arm"))
        shutdown_requested.set()

    threading.Thread(target=reader, name="servo-commands", daemon=True).start()
    # wait for start (or an early shutdown), then for the servo loop to end
    while not started.is_set() and not shutdown_requested.is_set():
        started.wait(0.05)
    if started.is_set():
        while servo.alive:  # it ends on its own fault, the STOP slot, or EOF/shutdown (a fault raised above)
            servo.join(0.05)
    fault = sup.fault
    send(ev="stopped", fault=None if fault is None else {"kind": fault.kind, "message": fault.message},
         fault_time=sup.fault_time, finish_reason=sup.finish_reason, stop_sent_at=servo.stop_sent_at,
         stop_returned_at=servo.stop_returned_at, stop_ack=servo.stop_ack, error_trace=servo.error_trace,
         periods_ms=(1e3 * servo.periods()).round(4).tolist(), rt_status=servo.rt_status,
         **{f"{k}_ms": (1e3 * v).round(4).tolist() for k, v in servo.cycle_times().items()})
    if not started.is_set():
        backend.stop_motion()
    shutdown_requested.wait()
    done, finished = shutdown_within(backend, SHUTDOWN_DEADLINE_S)
    send(ev="shutdown", done=done)
    try:  # the page's file goes with the process that used it last (the policy process may be gone)
        os.unlink(args["page"])
    except OSError:
        pass
    try:
        out.close()
    except (BrokenPipeError, OSError):
        pass
    # see ur5.py: destroying dead interfaces would abort the process; an abandoned shutdown thread still
    # holds its interfaces
    if release_dead_interfaces() or not finished:
        os._exit(0)
    return 0


# =============================================================================================
# policy-process side
class ServoProcess:
    """Policy-process handle of the servo loop running in the servo process (the ServoLoop API the
    runner and the policy loop use: schedule, rehome, start, join, alive, periods, stop timings)."""

    def __init__(self, owner: "UR5ProcessBackend", limits: SafetyLimits, supervisor: Supervisor):
        self.owner = owner
        self.limits = limits
        self.supervisor = supervisor
        self.dt = 1.0 / owner.servo_frequency
        self.stop_sent_at = self.stop_returned_at = self.stop_ack = None
        self.error_trace: Optional[str] = None
        self.rt_status = "?"
        self._periods = np.zeros(0)
        self._cycle_ms: dict = {}
        owner.servo = self
        supervisor.add_stop_listener(owner.request_stop)

    # -- API of ServoLoop
    def schedule(self, times, poses) -> None:
        poses = np.asarray(poses, np.float64)
        for i, p in enumerate(poses):  # the same checks as in-process, raised here in the policy loop
            safety.clamp_to_workspace(p, self.limits, f"action {i} of the new chunk")
        self.owner.send(op="schedule", times=[float(t) for t in times], poses=poses.tolist())

    def rehome(self, pose7) -> None:
        pose7 = safety.check_finite(pose7, "rehome pose")
        self.owner.send(op="rehome", pose=np.asarray(pose7, np.float64).tolist())

    def start(self, initial_pose7) -> None:
        initial = safety.check_finite(initial_pose7, "initial robot state")
        threading.Thread(target=self._relay_loop, name="servo-relay", daemon=True).start()
        self.owner.send(op="start", pose=np.asarray(initial, np.float64).tolist())

    def join(self, timeout: Optional[float] = None) -> bool:
        return self.owner.stopped.wait(timeout)

    @property
    def alive(self) -> bool:
        return not self.owner.stopped.is_set()

    def periods(self) -> np.ndarray:
        return self._periods / 1e3

    def cycle_times(self) -> dict:
        return {k: v / 1e3 for k, v in self._cycle_ms.items()}

    # -- from the servo process
    def _on_stopped(self, msg: dict) -> None:
        self.stop_sent_at, self.stop_returned_at = msg.get("stop_sent_at"), msg.get("stop_returned_at")
        self.stop_ack, self.error_trace = msg.get("stop_ack"), msg.get("error_trace")
        self.rt_status = msg.get("rt_status", "?")
        self._periods = np.asarray(msg.get("periods_ms") or [], np.float64)
        self._cycle_ms = {k: np.asarray(msg.get(f"{k}_ms") or [], np.float64) for k in ("check", "servo")}

    def _relay_loop(self) -> None:
        """Mirror the watchdog inputs (camera frame time, inference start, budgets) into the shared page."""
        sup, page = self.supervisor, self.owner.page
        while not self.owner.stopped.is_set():
            now = time.monotonic()
            page[MAX_FRAME_AGE] = sup.max_frame_age
            page[INFERENCE_BUDGET] = sup.inference_budget
            t0 = sup._inference_start
            page[INFERENCE_START] = math.nan if t0 is None else t0
            cam = sup.camera
            if cam is None:
                page[FRAME_TIME] = math.nan
            else:
                try:
                    check_camera_error(cam)
                except RuntimeFault as f:
                    sup.raise_fault(f)
                page[FRAME_TIME] = now - cam.age(now)
            time.sleep(RELAY_PERIOD_S)


class UR5ProcessBackend:
    """The ur5 backend with its servo loop in a separate process (the default for ``--robot ur5``).

    This process keeps only an RTDE receive interface for ``state()`` (TCP pose, gripper read-back);
    the control and IO interfaces, ``servoL``, the health checks and ``servoStop`` live in the servo
    process. ``servo_loop(limits, supervisor)`` returns the :class:`ServoProcess` handle. ``gripper``
    holds DigitalOutputGripper's keyword arguments (pin, tool, open_width, closed_width), or None."""

    name = "ur5"

    def __init__(self, host: str, *, servo_frequency: float = 0.0, lookahead: float = 0.1, gain: float = 300.0,
                 dry_run: bool = False, pacing: str = "rtde", watchdog_hz: float = 10.0, gripper: Optional[dict] = None,
                 task_status=None, rt_priority: int = 0, connect_timeout: float = 20.0, python: str = sys.executable):
        from sage_jax.runtime.backends.ur5 import check_servo_params

        check_servo_params(lookahead, gain, servo_frequency)
        self.host = host
        self.moves = not dry_run
        self.servo_frequency = float(servo_frequency)
        self.pacing_note = ""
        self._backend_args = dict(servo_frequency=float(servo_frequency), lookahead=float(lookahead),
                                  gain=float(gain), dry_run=bool(dry_run), pacing=pacing,
                                  watchdog_hz=float(watchdog_hz), connect_timeout=float(connect_timeout))
        self._gripper = gripper
        self._task_status = task_status
        self._rt_priority = int(rt_priority)
        self._python = python
        self._proc: Optional[subprocess.Popen] = None
        self._page_path: Optional[str] = None
        self.page: Optional[np.memmap] = None
        self._write_lock = threading.Lock()
        self._reader: Optional[threading.Thread] = None
        self._supervisor: Optional[Supervisor] = None
        self.servo: Optional[ServoProcess] = None
        self.stopped = threading.Event()  # the servo process reported its loop ended (or died)
        self._shutdown_reply = threading.Event()
        self._shutdown_done: list = []
        self._connected_msg: Optional[dict] = None
        self._connected = threading.Event()
        self.r = None
        self.gripper_reader = None
        self._shut = False

    # -- lifecycle
    def connect(self) -> None:
        """Connect this process's receive interface (validates the controller) -- the servo process is
        started by ``servo_loop`` once the safety limits are known."""
        from sage_jax.runtime.backends import ur5

        (_, self.r, _), _ = ur5.connect_interfaces(ur5._ur_rtde_interfaces, self.host, -1.0, False,
                                                   self._backend_args["connect_timeout"])
        if self._gripper is not None:
            from sage_jax.runtime.gripper import DigitalOutputGripper

            self.gripper_reader = DigitalOutputGripper(None, self.r, **self._gripper)

    def servo_loop(self, limits: SafetyLimits, supervisor: Supervisor, rt_priority: Optional[int] = None) -> ServoProcess:
        """Start the servo process (control script upload, watchdog, gripper IO) and return its handle."""
        fd, self._page_path = tempfile.mkstemp(prefix="sage_jax_servo_", dir="/dev/shm" if os.path.isdir("/dev/shm")
                                               else None)
        os.close(fd)
        self.page = _page(self._page_path, create=True)
        self._supervisor = supervisor
        args = {"host": self.host, "backend": self._backend_args, "gripper": self._gripper,
                "limits": limits.to_json(),
                "rt_priority": self._rt_priority if rt_priority is None else int(rt_priority), "page": self._page_path}
        args["limits"] = {k: (list(v) if isinstance(v, (tuple, np.ndarray)) else v) for k, v in args["limits"].items()}
        env = dict(os.environ, JAX_PLATFORMS="cpu")
        self._proc = subprocess.Popen([self._python, "-m", "sage_jax.runtime.servo_process", json.dumps(args)],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=None, text=True,
                                      bufsize=1, env=env)
        self._reader = threading.Thread(target=self._read_loop, name="servo-process-reader", daemon=True)
        self._reader.start()
        if not self._connected.wait(START_TIMEOUT_S) or self._connected_msg is None:
            self._kill()
            raise RuntimeFault("connection_lost", f"--robot_ip {self.host}: the servo process did not connect within "
                                                  f"{START_TIMEOUT_S:.0f} s")
        msg = self._connected_msg
        if msg.get("ev") == "connect_failed":
            self._kill()
            raise RuntimeFault(msg.get("kind", "connection_lost"), msg.get("message", "servo process failed"))
        self.servo_frequency = float(msg["servo_frequency"])
        self.pacing_note = msg.get("pacing_note", "")
        return ServoProcess(self, limits, supervisor)

    def _read_loop(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        for line in self._proc.stdout:
            try:
                msg = json.loads(line)
            except json.JSONDecodeError:
                continue
            ev = msg.get("ev")
            if ev in ("connected", "connect_failed"):
                self._connected_msg = msg
                self._connected.set()
            elif ev == "stopped":
                if self.servo is not None:
                    self.servo._on_stopped(msg)
                fault = msg.get("fault")
                sup = self._supervisor
                if fault is not None and sup is not None:
                    sup.raise_fault(RuntimeFault(fault["kind"], fault["message"]), when=msg.get("fault_time"))
                self.stopped.set()
            elif ev == "shutdown":
                self._shutdown_done = list(msg.get("done") or [])
                self._shutdown_reply.set()
        # EOF: the servo process is gone
        self._connected.set()
        if not self.stopped.is_set():
            code = self._proc.poll()
            if self._supervisor is not None and self.servo is not None:
                self._supervisor.raise_fault(RuntimeFault("exception", f"the servo process exited unexpectedly "
                                                                       f"(code {code}); see its stderr"))
            self.stopped.set()
        self._shutdown_reply.set()

    def send(self, **msg) -> None:
        with self._write_lock:
            if self._proc is None or self._proc.stdin is None or self._proc.poll() is not None:
                raise RuntimeFault("exception", "the servo process is not running")
            try:
                self._proc.stdin.write(json.dumps(msg) + "\n")
                self._proc.stdin.flush()
            except (BrokenPipeError, OSError) as e:
                raise RuntimeFault("exception", f"the servo process is gone ({e})") from e

    def request_stop(self) -> None:
        """Supervisor stop listener: one store into the shared page, seen at the servo process's next cycle."""
        if self.page is not None:
            self.page[STOP] = 1.0

    # -- the RobotBackend methods the policy process uses
    def state(self) -> RobotState:
        # A dropped network can leave the servo process blocked inside a ur_rtde call (its control
        # interface reconnecting), so that it reports nothing; this process's own receive interface
        # sees the loss too, and the policy loop reads the state every step.
        if not self.r.isConnected():
            raise RuntimeFault("connection_lost", f"{self.host}: RTDE receive interface lost its connection "
                                                  "(isConnected() is False)")
        pose = np.asarray(self.r.getActualTCPPose(), np.float64)
        width = float(self.gripper_reader.width()) if self.gripper_reader is not None else 0.0
        return RobotState(pose, width, time.monotonic())

    def task_status(self):
        return self._task_status() if self._task_status is not None else None

    def shutdown(self) -> list[str]:
        if self._shut:
            return []
        self._shut = True
        done: list = []
        if self._proc is not None:
            self.request_stop()
            try:
                self.send(op="shutdown")
            except RuntimeFault:
                pass
            try:
                self._proc.stdin.close()
            except Exception:
                pass
            if not self._shutdown_reply.wait(15.0):
                done.append("servo process did not shut down within 15 s (killed; its thread stacks are on stderr)")
                self._dump_stacks()
            done.extend(self._shutdown_done)
            try:
                self._proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._kill()
        if self.r is not None:
            try:
                self.r.disconnect()
                done.append("receive.disconnect (policy process)")
            except Exception as e:
                done.append(f"receive.disconnect (policy process) failed: {e}")
        if self._page_path is not None:
            try:
                os.unlink(self._page_path)
            except OSError:
                pass
        return done

    def _dump_stacks(self) -> None:
        import signal

        if self._proc is not None and self._proc.poll() is None:
            try:
                os.kill(self._proc.pid, signal.SIGUSR1)
                time.sleep(0.5)
            except OSError:
                pass

    def _kill(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait(5.0)


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv))
