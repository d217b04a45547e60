"""Unit tests of the emulator's pieces (no ur_rtde; one test uses raw loopback sockets)."""

import os
import struct

import numpy as np
import pytest

from sage_jax.runtime.emulator import KinematicArm, SimTaskArm, parse_version
from sage_jax.runtime.emulator import kinematics, pose_math, rtde_protocol as rp
from sage_jax.runtime.emulator.control_script import ControlScript, describe_command
from sage_jax.runtime.emulator.events import EventLog
from sage_jax.runtime.emulator.script_server import split_programs


def test_recipe_roundtrip_and_official_types():
    names = ["input_int_register_0", "input_double_register_0", "standard_digital_output_mask"]
    types = [rp.FIELD_TYPES[n] for n in names]
    assert types == ["INT32", "DOUBLE", "UINT8"]
    r = rp.Recipe(3, names, types)
    pkg = r.pack([24, 0.5, 8])
    size, ptype = rp.HEADER.unpack(pkg[:3])
    assert size == len(pkg) and ptype == rp.DATA_PACKAGE and pkg[3] == 3
    assert r.unpack(pkg[3:]) == dict(zip(names, [24, 0.5, 8]))
    # types ur_rtde decodes with its own table
    assert rp.FIELD_TYPES["actual_tool_accelerometer"] == "VECTOR3D"
    assert rp.FIELD_TYPES["joint_mode"] == "VECTOR6INT32"
    assert rp.FIELD_TYPES["runtime_state"] == "UINT32"
    assert rp.FIELD_TYPES["actual_digital_output_bits"] == "UINT64"
    assert rp.split_names(b"timestamp,actual_q,") == ["timestamp", "actual_q"]


def test_parse_version():
    assert parse_version((3, 15, 0))[:3] == (3, 15, 0)
    assert parse_version("5.11")[:3] == (5, 11, 0)
    assert len(parse_version("5.11.1")) == 4
    with pytest.raises(ValueError, match="CB3 3.x or e-Series 5.x"):
        parse_version("10.7")


def test_split_programs():
    text = "def rtde_control():\n  textmsg(1)\n  if x:\n    y()\n  end\nend\nset_digital_out(0, True)\ndef partial():\n  a"
    programs, commands, rest = split_programs(text)
    assert [p[0] for p in programs] == ["rtde_control"] and programs[0][1].endswith("end\n")
    assert commands == ["set_digital_out(0, True)"]
    assert rest.startswith("def partial")


def test_pose_math_and_builtin_kinematics():
    r = np.array([0.3, -2.0, 0.5])
    np.testing.assert_allclose(pose_math.matrix_to_rotvec(pose_math.rotvec_to_matrix(r)), r, atol=1e-9)
    home = kinematics.builtin_fk(kinematics.HOME_Q)
    goal = home + np.array([0.05, -0.03, 0.02, 0, 0, 0])
    q, ok = kinematics.builtin_ik(goal, kinematics.HOME_Q)
    assert ok
    lin, rot = pose_math.distance(kinematics.builtin_fk(q), goal)
    assert lin < 1e-6 and rot < 1e-6


def test_kinematic_arm_tracks_with_speed_cap():
    arm = KinematicArm(max_linear_speed=0.5)
    start = arm.tcp_pose()
    arm.set_servo_target(start + np.array([0.1, 0, 0, 0, 0, 0]))
    for _ in range(10):  # 10 × 8 ms at 0.5 m/s = 4 cm
        arm.advance(0.008)
    moved = arm.tcp_pose()[0] - start[0]
    assert moved == pytest.approx(0.04, abs=1e-6)
    assert np.max(np.abs(arm.joint_velocities())) > 0
    np.testing.assert_allclose(arm.kinematics.fk(arm.joint_positions()), arm.tcp_pose(), atol=1e-5)
    arm.stop()
    held = arm.tcp_pose()
    arm.advance(0.008)
    np.testing.assert_allclose(arm.tcp_pose(), held)
    with pytest.raises(ValueError, match="non-finite"):
        arm.set_servo_target([np.nan] * 6)


class _FakeEnv:
    def __init__(self):
        self.pose = np.array([0.4, 0.0, 0.3, 3.14, 0.0, 0.0])
        self.width = 0.08
        self.calls = []

    def set_target(self, pose, width):
        self.calls.append((np.array(pose), width))
        self.pose, self.width = np.array(pose), width

    def advance(self, dt):
        pass

    def tcp_pose(self):
        return self.pose

    def joint_positions(self):
        return np.zeros(6)

    def joint_velocities(self):
        return np.zeros(6)

    def gripper_width(self):
        return self.width

    def observe(self):
        return {"rgb": {"camera0": np.zeros((4, 4, 3), np.uint8)}, "proprio": np.zeros(7, np.float32)}


def test_sim_task_arm_gripper_on_digital_out_and_speed_cap():
    env = _FakeEnv()
    arm = SimTaskArm(env, gripper_output=2, open_width=0.08, closed_width=0.01, max_linear_speed=1.0)
    arm.set_digital_out(0, True)  # not the gripper output
    arm.advance(0.002)
    assert env.calls[-1][1] == 0.08
    arm.set_digital_out(2, True)
    arm.advance(0.002)
    assert env.calls[-1][1] == 0.01 and arm.gripper_width() == 0.01
    arm.set_digital_out(2, False)
    arm.set_servo_target(env.pose + np.array([0.1, 0, 0, 0, 0, 0]))
    arm.advance(0.002)  # at most 2 mm per 2 ms step
    assert env.calls[-1][0][0] == pytest.approx(0.402, abs=1e-9) and env.calls[-1][1] == 0.08
    assert arm.observe()["rgb"]["camera0"].shape == (4, 4, 3)


class _FakeCtrl:
    """Just enough controller for the control-script state machine."""

    def __init__(self):
        self.in_int, self.in_dbl = [0] * 48, [0.0] * 48
        self.out_int, self.out_dbl = [0] * 48, [0.0] * 48
        self.events = EventLog()
        self.arm = KinematicArm()
        self.kinematics = self.arm.kinematics
        self.period = 0.008
        self.program = None
        self.targets = []
        self.stops = 0
        self.protective = []

    def set_arm_target(self, pose, source):
        self.targets.append((source, np.array(pose)))
        self.arm.set_servo_target(pose)
        return True

    def arm_stop(self):
        self.stops += 1
        self.arm.stop()

    def protective_stop(self, source):
        self.protective.append(source)

    def pose_within_limits(self, pose):
        return pose[0] < 1.0

    def joints_within_limits(self, q):
        return True

    def set_watchdog(self, f, register):
        self.watchdog = (f, register)

    def script_error(self, msg):
        raise AssertionError(msg)


def _run(script, ctrl, cmd, ints=(), dbls=(), steps=1):
    ctrl.in_int[0] = cmd
    for i, v in enumerate(ints, start=1):
        ctrl.in_int[i] = v
    for i, v in enumerate(dbls):
        ctrl.in_dbl[i] = v
    for _ in range(steps):
        assert script.step(ctrl.period) is None
        ctrl.arm.advance(ctrl.period)


def test_control_script_register_handshake():
    ctrl = _FakeCtrl()
    script = ControlScript(ctrl, "def rtde_control():\n  global reg_offset_int = # x\n0  # RTDE Control Script Loaded (x)\nend\n")
    ctrl.program = script
    _run(script, ctrl, 0)
    assert ctrl.out_int[0] == 1  # signal_ready on start
    # edge-triggered command → done (2); clear → ready (1)
    _run(script, ctrl, 36, dbls=[2.0, 0, 0, 0, 0, 0])
    assert ctrl.out_int[0] == 2 and ctrl.out_int[1] == 0
    _run(script, ctrl, 0)
    assert ctrl.out_int[0] == 1
    _run(script, ctrl, 36, dbls=[0.3, 0, 0, 0, 0, 0])
    assert ctrl.out_int[:2] == [2, 1]
    _run(script, ctrl, 0)
    # unknown command: acknowledged
    _run(script, ctrl, 123)
    assert ctrl.out_int[0] == 2
    _run(script, ctrl, 0)
    # realtime servoL: processed every cycle, stays ready
    pose = ctrl.arm.tcp_pose() + np.array([0.01, 0, 0, 0, 0, 0])
    _run(script, ctrl, 24, dbls=list(pose) + [0.5, 0.5, 0.008, 0.1, 300], steps=3)
    assert ctrl.out_int[0] == 1 and ctrl.targets[-1][0] == "servoL"
    # blocking moveL: done only after arrival
    goal = ctrl.arm.tcp_pose() + np.array([0.0, 0.0, 0.02, 0, 0, 0])
    _run(script, ctrl, 3, ints=[0], dbls=list(goal) + [0.25, 1.2])
    assert ctrl.out_int[0] != 2
    _run(script, ctrl, 3, steps=200)
    assert ctrl.out_int[0] == 2
    assert pose_math.distance(ctrl.arm.tcp_pose(), goal)[0] < 1e-3
    _run(script, ctrl, 0)
    # protective stop: no done; stopScript ends the program
    _run(script, ctrl, 31)
    assert ctrl.protective == ["triggerProtectiveStop"] and ctrl.out_int[0] != 2
    _run(script, ctrl, 0)
    ctrl.in_int[0] = 255
    assert script.step(ctrl.period) == "end"


def test_describe_command():
    kind, data = describe_command(24, [24] + [0] * 47, [0.1, 0.2, 0.3, 0, 0, 0, 0.5, 0.5, 0.002, 0.1, 300] + [0.0] * 37)
    assert kind == "servoL" and data["pose"] == [0.1, 0.2, 0.3, 0, 0, 0] and data["gain"] == 300
    assert describe_command(99, [0] * 48, [0.0] * 48) == ("cmd", {"id": 99})


def _rtde_request(sock, ptype, payload=b""):
    sock.sendall(rp.frame(ptype, payload))
    size, rtype = rp.HEADER.unpack(_recv_exact(sock, 3))
    return rtype, _recv_exact(sock, size - 3)


def _recv_exact(sock, n):
    buf = b""
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        assert chunk, "emulator closed the connection"
        buf += chunk
    return buf


def test_in_process_core_raw_rtde_and_quick_restarts():
    """ControllerCore in this process, spoken to with raw sockets (no ur_rtde): negotiation,
    recipe ids in order, typed data packages at the controller rate, IN_USE; then start/stop the
    same address again at once (SO_REUSEADDR, clean shutdown)."""
    import socket
    import time

    from sage_jax.runtime.emulator import ControllerCore

    host = f"127.{58 + int(os.environ.get('PYTEST_XDIST_WORKER', 'gw0')[2:] or 0)}.0.40"
    for round_ in range(3):
        with ControllerCore(host, version=(5, 11, 0), kinematics="builtin") as core:
            a = socket.create_connection((host, 30004), timeout=2.0)
            b = socket.create_connection((host, 30004), timeout=2.0)
            assert _rtde_request(a, rp.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)) == (rp.REQUEST_PROTOCOL_VERSION, b"\x01")
            rtype, payload = _rtde_request(a, rp.GET_URCONTROL_VERSION)
            assert struct.unpack(">IIII", payload)[:3] == (5, 11, 0)
            rtype, payload = _rtde_request(a, rp.SETUP_OUTPUTS, struct.pack(">d", 500.0) + b"timestamp,actual_q,joint_mode,runtime_state,")
            assert payload[0] == 1 and payload[1:] == b"DOUBLE,VECTOR6D,VECTOR6INT32,UINT32"
            rtype, payload = _rtde_request(a, rp.SETUP_OUTPUTS, struct.pack(">d", 500.0) + b"no_such_field")
            assert payload[0] == 0 and payload[1:] == b"NOT_FOUND"
            assert _rtde_request(a, rp.SETUP_INPUTS, b"input_int_register_0,input_double_register_0")[1][0] == 1
            assert _rtde_request(a, rp.SETUP_INPUTS, b"input_int_register_1")[1][0] == 2
            in_use = _rtde_request(b, rp.SETUP_INPUTS, b"input_int_register_0")[1]
            assert in_use == b"\x00IN_USE"
            assert _rtde_request(a, rp.START) == (rp.START, b"\x01")
            stamps = []
            for _ in range(20):
                size, rtype = rp.HEADER.unpack(_recv_exact(a, 3))
                body = _recv_exact(a, size - 3)
                assert rtype == rp.DATA_PACKAGE and body[0] == 1
                fields = struct.unpack(">Bd6d6iI", body)
                stamps.append(fields[1])
                assert fields[8:14] == (253,) * 6 and fields[14] == 1  # joints running, program STOPPED
            assert np.median(np.diff(stamps)) == pytest.approx(0.002)
            # a client data package updates the registers
            a.sendall(rp.frame(rp.DATA_PACKAGE, struct.pack(">Bid", 1, 0, 1.5)))
            assert core.wait_until(lambda: core.in_dbl[0] == 1.5, 1.0)
            a.close()
            b.close()
            assert core.wait_until(lambda: core.rtde_connection_count == 0, 2.0)
            t0 = time.monotonic()
        assert time.monotonic() - t0 < 2.0, f"round {round_}: stop took too long"


def test_dashboard_replies_and_protective_stop_unlock_delay():
    from sage_jax.runtime.emulator import ControllerCore

    core = ControllerCore("127.0.58.41", version="5.11", unlock_delay_s=5.0, kinematics="builtin")  # not started
    ask = lambda line: core.dashboard_command(line)[0]  # noqa: E731
    assert ask("PolyscopeVersion").startswith("URSoftware 5.11.0.")
    assert ask("get serial number").isdigit() and ask("is in remote control") == "true"
    assert ask("robotmode") == "Robotmode: RUNNING" and ask("safetystatus") == "Safetystatus: NORMAL"
    assert ask("running") == "Program running: false" and ask("stop") == "Stopped"
    assert ask("load /programs/x.urp") == "Loading program: /programs/x.urp"
    assert ask("frobnicate") == "could not understand: 'frobnicate'"
    core.trigger_protective_stop()
    assert core.is_protective_stopped() and ask("safetymode") == "Safetymode: PROTECTIVE_STOP"
    assert ask("play") == "Failed to execute: play"
    assert ask("unlock protective stop").startswith("Cannot unlock protective stop until 5s after occurrence")
    core._protective_since -= 5.0  # as if 5 s had passed
    assert ask("unlock protective stop") == "Protective stop releasing" and not core.is_protective_stopped()
    core.trigger_emergency_stop()
    assert core.is_emergency_stopped() and ask("robotmode") == "Robotmode: POWER_OFF"
    assert ask("power on").startswith("Failed to execute")
    core.release_emergency_stop(power_on=False)
    assert ask("power on") == "Powering on" and ask("brake release") == "Brake releasing"
    assert ask("robotmode") == "Robotmode: RUNNING"
    assert core.dashboard_command("quit") == ("Disconnected", True)
    kinds = [e.kind for e in core.events.events()]
    assert kinds.count("dashboard") == 19 and "protective_stop" in kinds and "emergency_stop" in kinds
