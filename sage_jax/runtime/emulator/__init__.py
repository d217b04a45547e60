"""Emulated UR controller: the unmodified ur_rtde 1.6.5 client runs end to end against it on loopback.

Serves, on one host address: dashboard 29999, script port 30003 (receives ur_rtde's control
script), RTDE protocol v2 on 30004 (recipe ids in order per connection, official field types,
IN_USE across connections). A physics thread ticks once per controller period (CB3 3.x: 8 ms,
ur_rtde runs 125 Hz; e-Series 5.x: 2 ms, 500 Hz): it runs ur_rtde's control-script register
protocol (servoL/servoJ/speedL, servoStop/speedStop/stopL/stopJ, moveL/moveJ, stopScript,
setWatchdog/kickWatchdog, isPose/JointsWithinSafetyLimits, triggerProtectiveStop, FK/IK queries;
unknown commands acknowledged "done"), then advances the arm and streams state. It is a contract
test of the client library and of our runtime, not a model of motion quality or of the real
safety system. It never imports ur_rtde or MuJoCo (the sim arm comes from ``sage_jax.sim``).

Quick use (tests)::

    from sage_jax.runtime.emulator import EmulatedController, SimTaskArm
    with EmulatedController("127.0.0.2", version=(3, 15, 0)) as emu:     # kinematic arm, 125 Hz
        c = rtde_control.RTDEControlInterface("127.0.0.2")
        ...
        emu.trigger_protective_stop()
        ev = emu.events.first("servoStop", since=t_fault)               # ev.t is time.monotonic()

    arm = SimTaskArm(env)                    # env from sage_jax.sim; stays in this process
    with EmulatedController("127.0.0.3", arm=arm, version="5.11") as emu: ...  # 500 Hz

Dry run: ``python -m sage_jax.runtime.emulator --host 127.0.0.1 [--version 3.15] [--task push_buttons]``.

Public API
----------
``EmulatedController(host="127.0.0.1", arm=None, version=(3, 15, 0), *, task=None,
gripper_output=0, in_process=False, remote_control=True, serial_number="20185500001",
unlock_delay_s=0.0, custom_program_s=0.05, kinematics="auto")``
    The controller runs in a child process (ur_rtde's constructors hold the GIL, so a client and an
    in-process controller would deadlock). ``arm``: None/"kinematic" (``KinematicArm`` in the child)
    or an ``Arm`` object kept in this process and stepped by a bridge thread once per tick
    (``SimTaskArm(env)``: camera/test code can share the env under ``arm.lock``). ``task``: build
    ``SimTaskArm(sage_jax.sim.make_env(task))`` in the child instead. ``in_process=True``: threads
    in this process (only when the ur_rtde client is in another process). Use a distinct loopback
    address per instance (127.0.0.2, …): the ports are fixed. Non-127.0.0.1 hosts with 5.x make
    ur_rtde run its remote-control check (answered ``remote_control``).

    Attributes: ``host``, ``version`` (major, minor, bugfix, build), ``frequency`` (125.0 | 500.0),
    ``period`` (s), ``events`` (``EventLog`` interface), ``arm`` (the object passed, or None).
    Lifecycle: ``start() -> self``, ``stop()``, context manager.
    Faults: ``trigger_protective_stop()`` (safety_status_bits bit 2, safety mode 3, program PAUSED,
    arm held; cleared by dashboard ``unlock protective stop``, then ``reuploadScript()``),
    ``trigger_emergency_stop()`` (bits 6+7, safety mode 7, program STOPPED, robot POWER_OFF),
    ``release_emergency_stop(power_on=True)``, ``drop_connections(refuse_reconnect=True,
    dashboard=True) -> int`` (network loss: both interfaces' ``isConnected()`` turn False; servoL
    still returns True, as observed with ur_rtde), ``allow_connections()``.
    Queries: ``state() -> dict`` (runtime_state, robot_mode, safety_mode, safety_status_bits,
    program_running, protective_stopped, emergency_stopped, digital_output_bits, tcp_pose,
    target_pose, joint_positions, controller_time, ticks, overruns, rtde_connections,
    watchdog_frequency, arm_error), ``is_program_running()``, ``is_protective_stopped()``,
    ``is_emergency_stopped()``, ``digital_output(i) -> bool``, ``tcp_pose()``,
    ``joint_positions()``, ``recipes() -> list[dict]``, ``uploaded_scripts() -> list[(name, text)]``,
    ``observe()`` / ``gripper_width()`` (sim arm), ``cpu_seconds()`` (controller process CPU),
    ``pid``, ``wait_until(predicate, timeout)``, ``wait_for_event(kinds, timeout, since=None)``.

``EventLog``: ``events(kinds=None, since=None) -> list[Event]``, ``first(kinds, since=None)``,
``wait_for(kinds, timeout, since=None)``, ``count(kinds, since=None)``, ``clear()``;
``Event(t, kind, data)`` with ``t`` from ``time.monotonic()`` (the same clock in every process of
this machine). Event kinds: see ``events.EventLog``.

``Arm`` (protocol the controller drives, from its physics thread): ``set_servo_target(pose6)``
(TCP [x, y, z, rx, ry, rz], base frame, axis-angle), ``advance(dt)``, ``tcp_pose()``,
``joint_positions()``, ``joint_velocities()``, ``stop()``, ``set_digital_out(index, level)``.
``KinematicArm(q0=None, max_linear_speed=3.0, max_angular_speed=3.14, kinematics=None)``: TCP
tracks the target with a speed cap; joints by IK (``sage_jax.sim.ur5_kinematics`` if present).
``SimTaskArm(env, gripper_output=0, open_width=0.08, closed_width=0.0, max_linear_speed=1.0,
max_angular_speed=3.14)``: the simulator task env as the arm; DO ``gripper_output`` high closes
the gripper; ``lock``, ``observe()``, ``gripper_width()``.

``ControllerCore(host, arm=None, version=(3, 15, 0), ...)``: the in-process engine (same
queries/faults as methods, ``events`` an ``EventLog``); ``parse_version(v)``.
"""

from sage_jax.runtime.emulator.api import EmulatedController
from sage_jax.runtime.emulator.arm import Arm, KinematicArm
from sage_jax.runtime.emulator.controller import ControllerCore, parse_version
from sage_jax.runtime.emulator.events import Event, EventLog
from sage_jax.runtime.emulator.sim_arm import SimTaskArm

__all__ = ["Arm", "ControllerCore", "EmulatedController", "Event", "EventLog", "KinematicArm", "SimTaskArm", "parse_version"]
