"""ControllerCore: dashboard (29999), script port (30003) and RTDE (30004) servers around a
controller model (runtime/safety state, registers, control script, digital outputs) whose physics
thread advances the arm once per controller period (8 ms CB3, 2 ms e-Series)."""

from __future__ import annotations

import logging
import re
import threading
import time
from typing import Callable

import numpy as np

from sage_jax.runtime.emulator import control_script as cs
from sage_jax.runtime.emulator import dashboard_commands
from sage_jax.runtime.emulator import pose_math
from sage_jax.runtime.emulator import states as st
from sage_jax.runtime.emulator.arm import KinematicArm
from sage_jax.runtime.emulator.dashboard_server import DASHBOARD_PORT, DashboardServer
from sage_jax.runtime.emulator.events import EventLog, poll_until
from sage_jax.runtime.emulator.kinematics import Kinematics, load_kinematics
from sage_jax.runtime.emulator.rtde_server import RTDE_PORT, RTDEServer
from sage_jax.runtime.emulator.script_server import SCRIPT_PORT, ScriptServer

log = logging.getLogger(__name__)

_REG_RE = re.compile(r"^input_(int|double)_register_(\d+)$")
_BUILD = {3: 106331, 5: 108249}
UR5_SHOULDER = np.array([0.0, 0.0, 0.089159])
UR5_REACH_M = 0.9


def parse_version(version) -> tuple[int, int, int, int]:
    """(3, 15, 0), (5, 11, 0, 108249), "3.15", "5.11.1" → (major, minor, bugfix, build)."""
    if isinstance(version, str):
        parts = [int(p) for p in version.strip().split(".") if p != ""]
    else:
        parts = [int(p) for p in version]
    if not 2 <= len(parts) <= 4 or parts[0] not in (3, 5):
        raise ValueError(f"controller version must be CB3 3.x or e-Series 5.x like (3, 15, 0) or '5.11', got {version!r}")
    while len(parts) < 3:
        parts.append(0)
    if len(parts) == 3:
        parts.append(_BUILD[parts[0]])
    return tuple(parts)  # type: ignore[return-value]


def default_pose_within_limits(pose) -> bool:
    """Stand-in for the safety configuration: finite and within reach of the shoulder."""
    p = np.asarray(pose, dtype=float)
    return pose_math.is_finite_pose(p) and float(np.linalg.norm(p[:3] - UR5_SHOULDER)) <= UR5_REACH_M


def default_joints_within_limits(q) -> bool:
    a = np.asarray(q, dtype=float)
    return a.shape == (6,) and bool(np.all(np.isfinite(a))) and bool(np.all(np.abs(a) <= 2 * np.pi + 1e-6))


class ControllerCore:
    """The emulated controller, running as threads in *this* process.

    ur_rtde's Python bindings hold the GIL in blocking calls (the constructors at least), so a
    ur_rtde client must not run in the same process as a ControllerCore: use
    ``EmulatedController`` (which runs the core in a child process) from tests that also use
    ur_rtde, and ControllerCore directly only when the client lives in another process.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        arm=None,
        version=(3, 15, 0),
        *,
        remote_control: bool = True,
        serial_number: str = "20185500001",
        robot_model: str = "UR5",
        unlock_delay_s: float = 0.0,
        pose_within_limits: Callable | None = None,
        joints_within_limits: Callable | None = None,
        custom_program_s: float = 0.05,
        kinematics: Kinematics | str | None = None,
        ports: tuple[int, int, int] = (DASHBOARD_PORT, SCRIPT_PORT, RTDE_PORT),
    ):
        self.host = host
        self.version = parse_version(version)
        self.frequency = 125.0 if self.version[0] <= 3 else 500.0
        self.period = 1.0 / self.frequency
        if isinstance(kinematics, str):
            kinematics = load_kinematics(kinematics)
        self.kinematics = kinematics or getattr(arm, "kinematics", None) or load_kinematics()
        self.arm = arm if arm is not None else KinematicArm(kinematics=self.kinematics)
        self.events = EventLog()
        self.remote_control = bool(remote_control)
        self.serial_number = str(serial_number)
        self.robot_model = robot_model
        self.unlock_delay_s = float(unlock_delay_s)
        self._pose_ok = pose_within_limits or default_pose_within_limits
        self._joints_ok = joints_within_limits or default_joints_within_limits
        self.custom_program_s = float(custom_program_s)

        self._lock = threading.RLock()
        self.closing_event = threading.Event()
        # controller state (guarded by _lock)
        self.robot_mode = st.ROBOT_MODE_RUNNING
        self.safety_mode = st.SAFETY_NORMAL
        self.safety_status_bits = st.BIT_NORMAL
        self.runtime_state = st.RUNTIME_STOPPED
        self.program: cs.ControlScript | None = None
        self.program_name: str | None = None
        self._custom_until: float | None = None
        self._protective_since: float | None = None
        self._watchdog: tuple[float, str] | None = None
        self._last_kick: dict[str, float] = {}
        self.in_int = [0] * 48
        self.in_dbl = [0.0] * 48
        self.out_int = [0] * 48
        self.out_dbl = [0.0] * 48
        self.inputs: dict[str, object] = {}
        self.digital_output_bits = 0
        self.speed_fraction = 1.0
        self.analog_out = [0.0, 0.0]
        self.scripts: list[tuple[str, str]] = []
        self.control_script_text: str | None = None
        self._target_pose = np.asarray(self.arm.tcp_pose(), dtype=float)
        self._prev_pose = self._target_pose.copy()
        self._time = 0.0
        self._ticks = 0
        self.arm_error: str | None = None
        self._last_snapshot = self._snapshot()
        self.overruns = 0
        self._cmd_register = "input_int_register_0"

        h, s, r = ports
        self._dashboard = DashboardServer(self, host, h)
        self._script = ScriptServer(self, host, s)
        self._rtde = RTDEServer(self, host, r)
        self._thread: threading.Thread | None = None
        self._started = False

    # ------------------------------------------------------------------------------------
    # lifecycle
    def start(self) -> "ControllerCore":
        if self._started:
            return self
        servers = []
        try:
            for srv in (self._dashboard, self._script, self._rtde):
                srv.start()
                servers.append(srv)
        except Exception:
            self.closing_event.set()
            for srv in servers:
                srv.close()
            raise
        self._thread = threading.Thread(target=self._run, name=f"emu-physics-{self.host}", daemon=True)
        self._started = True
        self._thread.start()
        self.events.add("controller_started", host=self.host, version=list(self.version), frequency=self.frequency)
        return self

    def stop(self) -> None:
        if not self._started:
            return
        self.closing_event.set()
        for srv in (self._rtde, self._script, self._dashboard):
            srv.close()
        if self._thread is not None:
            self._thread.join(2.0)
        self._started = False
        self.events.add("controller_stopped")

    def __enter__(self) -> "ControllerCore":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------------------------
    # physics thread
    def _run(self) -> None:
        next_t = time.monotonic()
        while not self.closing_event.is_set():
            next_t += self.period
            try:
                self._tick(time.monotonic())
            except Exception as e:
                with self._lock:
                    if self.arm_error is None:  # report once; the arm is not stepped any more
                        log.exception("emulated UR controller: the physics tick failed; the program is stopped and the arm frozen")
                        self.arm_error = f"{type(e).__name__}: {e}"
                        self.events.add("arm_error", message=self.arm_error)
                    self._stop_program("arm/physics error (see log)")
                    self._rtde.publish(self._snapshot_safe(), time.monotonic())
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -5 * self.period:
                self.overruns += 1
                next_t = time.monotonic()

    def _tick(self, now: float) -> None:
        with self._lock:
            self._ticks += 1
            self._time += self.period
            if self.program is not None and self.runtime_state == st.RUNTIME_PLAYING:
                if self.program.step(self.period) == cs.END:
                    self._stop_program("stopScript")
            if self._custom_until is not None and now >= self._custom_until:
                self._custom_until = None
                if self.program is None:
                    self.runtime_state = st.RUNTIME_STOPPED
                    self.events.add("program_stopped", name=self.program_name, reason="finished")
            if self._watchdog is not None and self.runtime_state == st.RUNTIME_PLAYING:
                freq, reg = self._watchdog
                if now - self._last_kick.get(reg, 0.0) > 1.0 / freq:
                    self.events.add("watchdog_fired", frequency=freq)
                    self._stop_program("RTDE watchdog")
            if self.arm_error is None:
                self.arm.advance(self.period)
            snap = self._snapshot_safe()
        self._rtde.publish(snap, now)

    def _snapshot_safe(self) -> dict:
        if self.arm_error is None:
            try:
                self._last_snapshot = self._snapshot()
            except Exception as e:
                self.arm_error = f"{type(e).__name__}: {e}"
                self.events.add("arm_error", message=self.arm_error)
                log.exception("emulated UR controller: reading the arm failed; the arm is frozen")
        snap = dict(self._last_snapshot)
        snap.update(timestamp=self._time, runtime_state=self.runtime_state, safety_status_bits=self.safety_status_bits,
                    safety_mode=self.safety_mode, safety_status=self.safety_mode, robot_mode=self.robot_mode,
                    robot_status_bits=(1 if self.robot_mode >= st.ROBOT_MODE_POWER_ON else 0) | (2 if self.runtime_state == st.RUNTIME_PLAYING else 0),
                    actual_digital_output_bits=self.digital_output_bits & 0xFF, control_step=self._ticks,
                    _ii=tuple(self.in_int), _id=tuple(self.in_dbl), _oi=tuple(self.out_int), _od=tuple(self.out_dbl))
        return snap

    def _snapshot(self) -> dict:
        pose = np.asarray(self.arm.tcp_pose(), dtype=float)
        q = tuple(np.asarray(self.arm.joint_positions(), dtype=float).tolist())
        qd = tuple(np.asarray(self.arm.joint_velocities(), dtype=float).tolist())
        speed = tuple(pose_math.tcp_velocity(self._prev_pose, pose, self.period).tolist())
        self._prev_pose = pose
        running = self.runtime_state == st.RUNTIME_PLAYING
        powered = self.robot_mode >= st.ROBOT_MODE_POWER_ON
        return {
            "timestamp": self._time,
            "target_q": q,
            "target_qd": qd,
            "actual_q": q,
            "actual_qd": qd,
            "actual_TCP_pose": tuple(pose.tolist()),
            "actual_TCP_speed": speed,
            "target_TCP_pose": tuple(self._target_pose.tolist()),
            "target_TCP_speed": speed,
            "robot_mode": self.robot_mode,
            "joint_mode": (st.JOINT_RUNNING if self.robot_mode == st.ROBOT_MODE_RUNNING else st.JOINT_POWER_OFF,) * 6,
            "safety_mode": self.safety_mode,
            "safety_status": self.safety_mode,
            "safety_status_bits": self.safety_status_bits,
            "runtime_state": self.runtime_state,
            "robot_status_bits": (1 if powered else 0) | (2 if running else 0),
            "actual_digital_output_bits": self.digital_output_bits & 0xFF,
            "actual_configurable_digital_output_bits": (self.digital_output_bits >> 8) & 0xFF,
            "speed_scaling": self.speed_fraction,
            "target_speed_fraction": self.speed_fraction,
            "joint_temperatures": (30.0,) * 6,
            "actual_execution_time": 0.3,
            "target_execution_time": 0.3,
            "actual_main_voltage": 48.0,
            "actual_robot_voltage": 48.0 if powered else 0.0,
            "actual_robot_current": 0.6 if powered else 0.0,
            "actual_joint_voltage": (47.5 if powered else 0.0,) * 6,
            "actual_tool_accelerometer": (0.0, 0.0, 9.81),
            "standard_analog_output0": self.analog_out[0],
            "standard_analog_output1": self.analog_out[1],
            "tool_output_voltage": 24,
            "tool_temperature": 30.0,
            "control_step": self._ticks,
            "_ii": tuple(self.in_int),
            "_id": tuple(self.in_dbl),
            "_oi": tuple(self.out_int),
            "_od": tuple(self.out_dbl),
        }

    # ------------------------------------------------------------------------------------
    # hooks for the control script (called with the lock held)
    def set_arm_target(self, pose, source: str) -> bool:
        pose = np.asarray(pose, dtype=float)
        if not pose_math.is_finite_pose(pose):
            self.script_error(f"{source}: target pose is not finite {pose.tolist()}")
            return False
        if self.arm_error is not None:
            return False
        try:
            self.arm.set_servo_target(pose)
        except Exception as e:
            self.script_error(f"{source}: arm rejected target: {e}")
            return False
        self._target_pose = pose.copy()
        return True

    def arm_stop(self) -> None:
        if self.arm_error is not None:
            return
        self.arm.stop()
        self._target_pose = np.asarray(self.arm.tcp_pose(), dtype=float)

    def script_error(self, message: str) -> None:
        self.events.add("script_error", message=message)
        self._stop_program(f"script error: {message}")

    def set_watchdog(self, frequency: float, register: str) -> None:
        if not (frequency > 0 and np.isfinite(frequency)):
            self.script_error(f"setWatchdog: invalid frequency {frequency}")
            return
        self._watchdog = (float(frequency), register)
        self._last_kick[register] = time.monotonic()

    def pose_within_limits(self, pose) -> bool:
        return bool(self._pose_ok(np.asarray(pose, dtype=float)))

    def joints_within_limits(self, q) -> bool:
        return bool(self._joints_ok(np.asarray(q, dtype=float)))

    def protective_stop(self, source: str = "injected") -> None:
        with self._lock:
            if self.safety_status_bits & st.BIT_PROTECTIVE_STOPPED:
                return
            self.safety_status_bits = st.BIT_PROTECTIVE_STOPPED
            self.safety_mode = st.SAFETY_PROTECTIVE_STOP
            self._protective_since = time.monotonic()
            if self.program is not None:
                self.program.halt_motion()
            if self.runtime_state == st.RUNTIME_PLAYING:
                self.runtime_state = st.RUNTIME_PAUSED
            self._watchdog = None
            self.arm_stop()
            self.events.add("protective_stop", source=source)

    def _stop_program(self, reason: str) -> None:
        was = self.program is not None or self._custom_until is not None or self.runtime_state != st.RUNTIME_STOPPED
        if self.program is not None:
            self.program.halt_motion()
        self.program = None
        self._custom_until = None
        self._watchdog = None
        self.runtime_state = st.RUNTIME_STOPPED
        self.arm_stop()
        if was:
            self.events.add("program_stopped", name=self.program_name, reason=reason)

    # ------------------------------------------------------------------------------------
    # hooks for the servers
    def on_rtde_event(self, kind: str, **data) -> None:
        self.events.add(kind, **data)

    def on_rtde_inputs(self, conn, values: dict) -> None:
        now = time.monotonic()
        with self._lock:
            for name, v in values.items():
                m = _REG_RE.match(name)
                if m:
                    (self.in_int if m.group(1) == "int" else self.in_dbl)[int(m.group(2))] = v
                else:
                    self.inputs[name] = v
                if name in (self._cmd_register, "input_int_register_0", "input_int_register_24"):
                    self._last_kick[name] = now
            self._apply_io(values)
            cmd = values.get(self._cmd_register)
            if cmd:
                off = int(self._cmd_register.rsplit("_", 1)[1])
                kind, data = cs.describe_command(cmd, self.in_int[off:], self.in_dbl[off:])
                self.events.add(kind, t=now, **data)

    def _apply_io(self, values: dict) -> None:
        changed = []
        for prefix, base, width in (("standard", 0, 8), ("configurable", 8, 8), ("tool", 16, 2)):
            mask = values.get(f"{prefix}_digital_output_mask")
            if mask:
                levels = int(values.get(f"{prefix}_digital_output", 0))
                for i in range(width):
                    if mask & (1 << i):
                        bit = 1 << (base + i)
                        new = bool(levels & (1 << i))
                        if bool(self.digital_output_bits & bit) != new:
                            changed.append((base + i, new))
                        self.digital_output_bits = (self.digital_output_bits | bit) if new else (self.digital_output_bits & ~bit)
        if values.get("speed_slider_mask"):
            self.speed_fraction = float(values.get("speed_slider_fraction", self.speed_fraction))
        amask = values.get("standard_analog_output_mask")
        if amask:
            for i in range(2):
                if amask & (1 << i):
                    self.analog_out[i] = float(values.get(f"standard_analog_output_{i}", 0.0))
        for index, level in changed:
            self.arm.set_digital_out(index, level)
            self.events.add("digital_out", index=index, level=level)

    def on_program(self, name: str, text: str) -> None:
        with self._lock:
            self.scripts.append((name, text))
            marker = cs.MARKER_RE.search(text)
            self.events.add("script_uploaded", name=name, bytes=len(text), marker=marker.group(0) if marker else None)
            if self.program is not None or self._custom_until is not None or self.runtime_state != st.RUNTIME_STOPPED:
                self._stop_program(f"replaced by program {name!r}")
            why = self._cannot_run_reason()
            if why:
                self.events.add("script_error", message=f"program {name!r} not started: {why}")
                return
            self.program_name = name
            if name == "rtde_control" or marker:
                self.program = cs.ControlScript(self, text)
                self.control_script_text = text
                self._cmd_register = f"input_int_register_{self.program.off_int}"
            else:
                self._custom_until = time.monotonic() + self.custom_program_s
            self.runtime_state = st.RUNTIME_PLAYING
            self.events.add("program_started", name=name)

    def _cannot_run_reason(self) -> str | None:
        if self.safety_status_bits & (st.BIT_EMERGENCY_STOPPED | st.BIT_ROBOT_EMERGENCY_STOPPED):
            return "emergency stop"
        if self.safety_status_bits & st.BIT_PROTECTIVE_STOPPED:
            return "protective stop"
        if self.robot_mode != st.ROBOT_MODE_RUNNING:
            return f"robot mode is {st.ROBOT_MODE_NAMES.get(self.robot_mode)}"
        return None

    def on_script_command(self, line: str) -> None:
        self.events.add("script_command", text=line)

    # ------------------------------------------------------------------------------------
    # dashboard
    def dashboard_command(self, line: str) -> tuple[str, bool]:
        reply, close = dashboard_commands.reply(self, line)
        self.events.add("dashboard", line=line, reply=reply)
        return reply, close

    def _clear_protective_stop(self) -> None:
        if self.safety_status_bits & st.BIT_PROTECTIVE_STOPPED:
            self.safety_status_bits = st.BIT_NORMAL
            self.safety_mode = st.SAFETY_NORMAL
            self._protective_since = None
            self.events.add("protective_stop_released")

    # ------------------------------------------------------------------------------------
    # fault injection (tests)
    def trigger_protective_stop(self) -> None:
        """As if the safety system tripped: safety_status_bits bit 2, program PAUSED, arm held."""
        self.protective_stop("injected")

    def trigger_emergency_stop(self) -> None:
        """E-stop pressed: bits 6 and 7, safety mode ROBOT_EMERGENCY_STOP, program STOPPED,
        robot POWER_OFF. Stays until ``release_emergency_stop()``."""
        with self._lock:
            self.safety_status_bits = st.BIT_ROBOT_EMERGENCY_STOPPED | st.BIT_EMERGENCY_STOPPED
            self.safety_mode = st.SAFETY_ROBOT_EMERGENCY_STOP
            self._stop_program("emergency stop")
            self.robot_mode = st.ROBOT_MODE_POWER_OFF
            self.events.add("emergency_stop")

    def release_emergency_stop(self, power_on: bool = True) -> None:
        """E-stop button released; with power_on the robot is RUNNING again (else POWER_OFF
        until dashboard ``power on`` + ``brake release``)."""
        with self._lock:
            self.safety_status_bits = st.BIT_NORMAL
            self.safety_mode = st.SAFETY_NORMAL
            self._protective_since = None
            if power_on:
                self.robot_mode = st.ROBOT_MODE_RUNNING
            self.events.add("emergency_stop_released")

    def drop_connections(self, refuse_reconnect: bool = True, dashboard: bool = True) -> int:
        """Network loss: close every RTDE (and, with dashboard, dashboard) connection; with
        refuse_reconnect, new connections are refused until ``allow_connections()``, so the
        client's reconnect fails and ``isConnected()`` turns False on both interfaces.

        dashboard=False (RTDE only) is a partial failure that ur_rtde 1.6.5 handles badly: its
        control interface reconnects to the dashboard, keeps ``isConnected()`` True, and a later
        write can abort the client process from a C++ thread ("write: Broken pipe").
        Returns the number of connections closed."""
        n = self._rtde.drop(refuse_reconnect)
        if dashboard:
            n += self._dashboard.drop(refuse_reconnect)
        self.events.add("connections_dropped", count=n, refuse_reconnect=refuse_reconnect, dashboard=dashboard)
        return n

    def allow_connections(self) -> None:
        self._rtde.allow()
        self._dashboard.allow()

    # ------------------------------------------------------------------------------------
    # queries (tests)
    def is_program_running(self) -> bool:
        return self.runtime_state == st.RUNTIME_PLAYING

    def is_protective_stopped(self) -> bool:
        return bool(self.safety_status_bits & st.BIT_PROTECTIVE_STOPPED)

    def is_emergency_stopped(self) -> bool:
        return bool(self.safety_status_bits & st.BIT_EMERGENCY_STOPPED)

    def digital_output(self, index: int) -> bool:
        return bool(self.digital_output_bits & (1 << index))

    def tcp_pose(self) -> np.ndarray:
        with self._lock:
            return np.asarray(self.arm.tcp_pose(), dtype=float)

    def joint_positions(self) -> np.ndarray:
        with self._lock:
            return np.asarray(self.arm.joint_positions(), dtype=float)

    @property
    def recipes(self) -> list[dict]:
        """Every RTDE recipe setup seen: connection number, direction ("output"|"input"), id, names, types."""
        return list(self._rtde.recipe_log)

    @property
    def rtde_connection_count(self) -> int:
        return len(self._rtde.connections)

    @property
    def controller_time(self) -> float:
        return self._time

    def state(self) -> dict:
        """A JSON-friendly summary of the controller state."""
        with self._lock:
            return {
                "runtime_state": self.runtime_state,
                "robot_mode": self.robot_mode,
                "safety_mode": self.safety_mode,
                "safety_status_bits": self.safety_status_bits,
                "program_running": self.runtime_state == st.RUNTIME_PLAYING,
                "program_name": self.program_name,
                "protective_stopped": self.is_protective_stopped(),
                "emergency_stopped": self.is_emergency_stopped(),
                "digital_output_bits": self.digital_output_bits,
                "tcp_pose": list(self._last_snapshot["actual_TCP_pose"]),  # as last streamed
                "target_pose": self._target_pose.tolist(),
                "joint_positions": list(self._last_snapshot["actual_q"]),
                "arm_error": self.arm_error,
                "controller_time": self._time,
                "ticks": self._ticks,
                "overruns": self.overruns,
                "rtde_connections": len(self._rtde.connections),
                "watchdog_frequency": self._watchdog[0] if self._watchdog else None,
            }

    def wait_until(self, predicate: Callable[[], bool], timeout: float, poll: float = 0.005) -> bool:
        return poll_until(predicate, timeout, poll)
