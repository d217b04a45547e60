"""The emulated UR controller against the real ur_rtde 1.6.5 client on loopback.

Every emulator runs in a child process (ur_rtde's constructors hold the GIL). Each emulator gets
its own loopback address (the UR ports are fixed); this file uses 127.58.0.x (127.59.0.x … for pytest-xdist workers). Every wait is
bounded: ur_rtde's own timeouts (3 s ready, 5 s script start) and the polls below.
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

rtde_control = pytest.importorskip("rtde_control")
rtde_receive = pytest.importorskip("rtde_receive")
rtde_io = pytest.importorskip("rtde_io")
dashboard_client = pytest.importorskip("dashboard_client")

from sage_jax.runtime.emulator import EmulatedController, KinematicArm  # noqa: E402

# 127.<58 + xdist worker>.0.x: unique per test and per pytest-xdist worker
_NET = 58 + int(os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:] or 0)
HOST_CB3, HOST_DROP, HOST_ESERIES, HOST_CLI, HOST_BRIDGE, HOST_NO_REMOTE, HOST_SIM = (f"127.{_NET}.0.{i}" for i in range(1, 8))

# -- canary: what ur_rtde 1.6.5 uploads and registers. A change here means ur-rtde changed:
# re-check the control-script command ids/registers in control_script.py before updating.
UR_RTDE_MARKER = "RTDE Control Script Loaded (14.02.2024-12:23)"
SCRIPT_SHA256 = {
    "3.15": ("03eab57fade59ca03c8df5453c7aa11165f65a89edd68df6111951ba43318b10", 38544),
    "5.11": ("596761a93dfb175355b265245f9b94f8807528bf7ff85a654a61448f82ae8bf8", 42163),
}
CONTROL_OUTPUTS = ["timestamp", "robot_status_bits", "safety_status_bits", "runtime_state"] + [
    f"output_int_register_{i}" for i in range(3)] + [f"output_double_register_{i}" for i in range(6)]
# input recipes 1..23 of the control connection, compactly: "iN" int register N, "dA-B" doubles A..B
CONTROL_INPUTS = [
    "i0 d0-7 i1", "i0 d0-10", "i0 i1 i2 i3 i4 i5 i6 i7 d0-17", "i0", "i0 d0-8", "i0 d0-5", "i0 d0-3", "i0 d0",
    "i0 i1", "i0 d0-13", "i0", "i0 d0-11", "i0 d0-7", "i0 d0-13", "i0 i1", "i0 d0-12", "i0 i1 i2 i3 i4 i5 i6 d0-5",
    "i0 i1 d0-6", "i0 d0 i1", "i0 d0-9", "i0 d0-5 i1", "i0 d0-17", "i0 external_force_torque",
]
IO_INPUTS = [[]] + [[f"{p}_mask", p] for p in ("standard_digital_output", "tool_digital_output")] + [
    ["speed_slider_mask", "speed_slider_fraction"],
    ["standard_analog_output_mask", "standard_analog_output_type", "standard_analog_output_0", "standard_analog_output_1"],
    ["configurable_digital_output_mask", "configurable_digital_output"],
] + [[f"input_int_register_{i}"] for i in range(18, 23)] + [[f"input_double_register_{i}"] for i in range(18, 23)]


def _expand(spec: str) -> list[str]:
    names = []
    for tok in spec.split():
        if tok[0] == "i" and tok[1:].isdigit():
            names.append(f"input_int_register_{tok[1:]}")
        elif tok[0] == "d" and tok[1].isdigit():
            a, _, b = tok[1:].partition("-")
            names += [f"input_double_register_{i}" for i in range(int(a), int(b or a) + 1)]
        else:
            names.append(tok)
    return names


def _wait(pred, timeout=2.0, poll=0.01) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll)
    return bool(pred())


def _ensure_running(rig) -> None:
    if not rig.c.isProgramRunning():
        assert rig.c.reuploadScript()
        assert _wait(rig.c.isProgramRunning, 5.0), "control script did not restart"


class _Rig:
    def __init__(self, host, version, **kw):
        self.emu = EmulatedController(host, version=version, **kw).start()
        self.host = host
        self.r = rtde_receive.RTDEReceiveInterface(host)
        self.c = rtde_control.RTDEControlInterface(host)
        self.io = rtde_io.RTDEIOInterface(host)
        self.d = dashboard_client.DashboardClient(host)
        self.d.connect()

    def close(self):
        for client in (self.c, self.r, self.io, self.d):
            try:
                client.disconnect()
            except RuntimeError:
                pass
        self.emu.stop()


@pytest.fixture(scope="module")
def cb3():
    rig = _Rig(HOST_CB3, (3, 15, 0))
    yield rig
    rig.close()


def test_connect_and_receive_all_fields(cb3):
    r, c = cb3.r, cb3.c
    assert c.isConnected() and r.isConnected() and cb3.io.isConnected() and cb3.d.isConnected()
    assert c.isProgramRunning()
    assert cb3.d.robotmode() == "Robotmode: RUNNING"
    assert cb3.d.running()
    assert r.getRobotMode() == 7 and r.getSafetyMode() == 1 and r.getRuntimeState() == 2
    assert r.getSafetyStatusBits() == 1 and not r.isProtectiveStopped() and not r.isEmergencyStopped()
    np.testing.assert_allclose(r.getActualTCPPose(), cb3.emu.tcp_pose(), atol=1e-6)
    assert len(r.getActualQ()) == 6 and len(r.getActualQd()) == 6 and len(r.getTargetQ()) == 6
    assert r.getActualToolAccelerometer() == pytest.approx([0.0, 0.0, 9.81])
    assert r.getJointMode() == [253] * 6
    assert r.getSpeedScaling() == 1.0 and r.getJointTemperatures() == [30.0] * 6
    assert r.getRobotStatus() & 3 == 3
    t0 = r.getTimestamp()
    assert _wait(lambda: r.getTimestamp() > t0 + 0.05, 1.0)
    # the receive connection subscribed to every field it knows, and the emulator knew them all
    recv = [x for x in cb3.emu.recipes() if x["direction"] == "output" and len(x["names"]) > 20]
    assert recv and len(recv[0]["names"]) == 57 and "NOT_FOUND" not in recv[0]["types"]


def test_canary_uploaded_script_and_recipes(cb3):
    scripts = cb3.emu.uploaded_scripts()
    name, text = scripts[0]
    assert name == "rtde_control"
    assert UR_RTDE_MARKER in text, "ur_rtde's control script changed (version marker) — ur-rtde was bumped?"
    sha, size = SCRIPT_SHA256["3.15"]
    assert (hashlib.sha256(text.encode()).hexdigest(), len(text)) == (sha, size), (
        "ur_rtde's uploaded control script changed: re-verify the command ids and registers in "
        "sage_jax/runtime/emulator/control_script.py, then update SCRIPT_SHA256")
    control_conn = next(x["connection"] for x in cb3.emu.recipes() if x["names"] == CONTROL_OUTPUTS)
    inputs = [x for x in cb3.emu.recipes() if x["connection"] == control_conn and x["direction"] == "input"]
    assert [x["id"] for x in inputs] == list(range(1, 24))
    assert [x["names"] for x in inputs] == [_expand(s) for s in CONTROL_INPUTS], "ur_rtde's input recipes changed"
    io_conn = next(x["connection"] for x in cb3.emu.recipes() if x["names"][:1] == ["input_int_register_23"])
    io = [x["names"] for x in cb3.emu.recipes() if x["connection"] == io_conn and x["direction"] == "input"]
    assert io == [["input_int_register_23"] + n for n in IO_INPUTS], "ur_rtde's IO recipes changed"


def test_moveL_reaches_target(cb3):
    _ensure_running(cb3)
    start = np.array(cb3.r.getActualTCPPose())
    goal = start + np.array([0.0, 0.03, -0.04, 0, 0, 0])
    t0 = time.monotonic()
    assert cb3.c.moveL(goal.tolist(), 0.25, 1.2)
    took = time.monotonic() - t0
    np.testing.assert_allclose(cb3.r.getActualTCPPose(), goal, atol=2e-3)
    assert 0.15 < took < 2.0
    ev = cb3.emu.events.first("moveL", since=t0)
    assert ev is not None and ev.data["pose"] == pytest.approx(goal.tolist()) and ev.data["speed"] == 0.25
    assert cb3.c.moveL(start.tolist(), 0.5, 1.2)


def test_servoL_streaming_125hz_then_servoStop(cb3):
    _ensure_running(cb3)
    c, r, emu = cb3.c, cb3.r, cb3.emu
    target = np.array(r.getActualTCPPose())
    start = target.copy()
    t_begin = time.monotonic()
    calls = []
    for _ in range(63):  # 0.5 s at 125 Hz, +0.2 mm per step
        t_cycle = c.initPeriod()
        target[0] += 0.0002
        a = time.perf_counter()
        assert c.servoL(target.tolist(), 0.5, 0.5, 1 / 125, 0.1, 300)
        calls.append(time.perf_counter() - a)
        c.waitPeriod(t_cycle)
    t_stop = time.monotonic()
    assert c.servoStop()
    servo = emu.events.events("servoL", since=t_begin)
    stop = emu.events.first("servoStop", since=t_stop)
    assert len(servo) == 63 and servo[-1].data["pose"] == pytest.approx(target.tolist())
    assert servo[-1].data["gain"] == 300 and servo[-1].data["lookahead_time"] == pytest.approx(0.1)
    assert stop is not None and 0 <= stop.t - t_stop < 0.05  # servoStop reached the controller
    assert emu.events.count("servoL", since=stop.t) == 0
    intervals = np.diff([e.t for e in servo])
    assert 0.006 < float(np.median(intervals)) < 0.010
    assert _wait(lambda: abs(r.getActualTCPPose()[0] - target[0]) < 1e-3, 1.0)
    assert r.getActualTCPPose()[0] - start[0] > 0.012  # moved ~12.6 mm
    held = r.getActualTCPPose()
    time.sleep(0.05)
    np.testing.assert_allclose(r.getActualTCPPose(), held, atol=1e-9)  # stopped
    assert float(np.median(calls)) < 0.002  # servoL is non-blocking
    assert c.moveL(start.tolist(), 0.5, 1.2)


def test_safety_limit_queries_and_unknown_commands(cb3):
    _ensure_running(cb3)
    c = cb3.c
    pose = cb3.r.getActualTCPPose()
    assert c.isPoseWithinSafetyLimits(pose)
    assert not c.isPoseWithinSafetyLimits([2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert c.isJointsWithinSafetyLimits(cb3.r.getActualQ())
    assert not c.isJointsWithinSafetyLimits([10.0, 0, 0, 0, 0, 0])
    assert c.setPayload(0.5, [0, 0, 0.05])  # acknowledged ("done"), no model behind it
    assert c.zeroFtSensor()
    fk = c.getForwardKinematics()
    np.testing.assert_allclose(fk, pose, atol=1e-6)
    assert c.speedStop()


def test_digital_outputs(cb3):
    io, r, emu = cb3.io, cb3.r, cb3.emu
    t0 = time.monotonic()
    assert io.setStandardDigitalOut(3, True)
    assert _wait(lambda: r.getDigitalOutState(3), 1.0)
    assert r.getActualDigitalOutputBits() & 0xFF == 8 and emu.digital_output(3)
    assert io.setStandardDigitalOut(3, False)
    assert _wait(lambda: not r.getDigitalOutState(3), 1.0)
    levels = [(e.data["index"], e.data["level"]) for e in emu.events.events("digital_out", since=t0)]
    assert levels == [(3, True), (3, False)]


def test_second_control_interface_is_refused(cb3):
    with pytest.raises(RuntimeError, match="already in use"):
        rtde_control.RTDEControlInterface(HOST_CB3)


def test_watchdog(cb3):
    _ensure_running(cb3)
    c, emu = cb3.c, cb3.emu
    assert c.setWatchdog(10.0)
    t_kick = time.monotonic()
    while time.monotonic() - t_kick < 0.3:  # kicked at 100 Hz: stays alive
        assert c.kickWatchdog()
        t_last_kick = time.monotonic()
        time.sleep(0.01)
    assert emu.events.first("watchdog_fired", since=t_kick) is None and c.isProgramRunning()
    ev = emu.events.wait_for("watchdog_fired", 1.0, since=t_kick)
    assert ev is not None and 0.08 < ev.t - t_last_kick < 0.3  # fires 1/10 s after the last kick
    assert _wait(lambda: not c.isProgramRunning(), 1.0)
    _ensure_running(cb3)


def test_protective_stop_triggered_by_client_and_injected(cb3):
    _ensure_running(cb3)
    c, r, d, emu = cb3.c, cb3.r, cb3.d, cb3.emu
    pose = r.getActualTCPPose()
    c.triggerProtectiveStop()
    assert _wait(r.isProtectiveStopped, 1.0)
    assert r.getSafetyStatusBits() & 4 and r.getSafetyMode() == 3 and r.getRuntimeState() == 4
    assert not c.isProgramRunning()
    assert not c.servoL(pose, 0.5, 0.5, 0.008, 0.1, 300)  # commands return False, no exception
    assert not c.moveL(pose, 0.25, 1.2)
    assert d.safetymode() == "Safetymode: PROTECTIVE_STOP"
    d.unlockProtectiveStop()
    assert _wait(lambda: not r.isProtectiveStopped(), 1.0)
    _ensure_running(cb3)
    # injected (as if the safety system tripped) while servoing
    t0 = time.monotonic()
    emu.trigger_protective_stop()
    assert _wait(r.isProtectiveStopped, 1.0)
    assert emu.events.first("protective_stop", since=t0).data["source"] == "injected"
    assert not c.servoL(pose, 0.5, 0.5, 0.008, 0.1, 300)
    d.unlockProtectiveStop()
    _ensure_running(cb3)
    assert c.servoL(pose, 0.5, 0.5, 0.008, 0.1, 300) and c.servoStop()


def test_emergency_stop(cb3):
    _ensure_running(cb3)
    c, r, d, emu = cb3.c, cb3.r, cb3.d, cb3.emu
    emu.trigger_emergency_stop()
    assert _wait(r.isEmergencyStopped, 1.0)
    assert r.getSafetyStatusBits() & (1 << 7) and r.getRobotMode() == 3
    assert not c.isProgramRunning()
    assert not c.moveL(r.getActualTCPPose(), 0.25, 1.2)
    assert d.robotmode() == "Robotmode: POWER_OFF"
    emu.release_emergency_stop(power_on=False)
    d.powerOn()
    d.brakeRelease()
    assert _wait(lambda: r.getRobotMode() == 7 and not r.isEmergencyStopped(), 1.0)
    _ensure_running(cb3)


def test_nan_servoL_reaches_controller_and_stops_the_program(cb3):
    """ur_rtde does not check the pose: the NaN arrives; the controller's IK fails, the program stops."""
    _ensure_running(cb3)
    t0 = time.monotonic()
    assert cb3.c.servoL([float("nan")] * 6, 0.5, 0.5, 0.008, 0.1, 300)
    ev = cb3.emu.events.wait_for("script_error", 1.0, since=t0)
    assert ev is not None and "not finite" in ev.data["message"]
    assert np.all(np.isnan(cb3.emu.events.first("servoL", since=t0).data["pose"]))
    assert _wait(lambda: not cb3.c.isProgramRunning(), 1.0)
    _ensure_running(cb3)


def test_async_moveL_and_moveJ(cb3):
    _ensure_running(cb3)
    c, r = cb3.c, cb3.r
    start = r.getActualTCPPose()
    goal = list(start)
    goal[2] += 0.03
    t0 = time.monotonic()
    assert c.moveL(goal, 0.25, 1.2, True)
    assert time.monotonic() - t0 < 0.1  # returns at once
    assert _wait(lambda: c.getAsyncOperationProgress() < 0, 2.0)  # finished
    np.testing.assert_allclose(r.getActualTCPPose(), goal, atol=2e-3)
    q = r.getActualQ()
    q_goal = [x + 0.05 for x in q]
    assert c.moveJ(q_goal, 1.0, 1.4)
    np.testing.assert_allclose(r.getActualQ(), q_goal, atol=1e-3)
    assert c.moveL(start, 0.5, 1.2)


def test_connection_drop():
    with EmulatedController(HOST_DROP, version=(3, 15, 0)) as emu:
        r = rtde_receive.RTDEReceiveInterface(HOST_DROP)
        c = rtde_control.RTDEControlInterface(HOST_DROP)
        pose = r.getActualTCPPose()
        assert c.servoL(pose, 0.5, 0.5, 0.008, 0.1, 300)
        t0 = time.monotonic()
        assert emu.drop_connections() == 3  # RTDE receive + control, dashboard of the control interface
        assert _wait(lambda: not c.isConnected() and not r.isConnected(), 3.0)
        print(f"isConnected() False {time.monotonic() - t0:.3f} s after the drop")
        # the documented ur_rtde quirk: after a drop servoL still returns True
        assert c.servoL(pose, 0.5, 0.5, 0.008, 0.1, 300)
        assert emu.events.first("connections_dropped").data["count"] == 3
        for client in (c, r):
            try:
                client.disconnect()
            except RuntimeError:
                pass


def test_eseries_500hz_remote_control_check_and_servoL():
    with EmulatedController(HOST_ESERIES, version=(5, 11, 0)) as emu:
        assert emu.frequency == 500.0
        r = rtde_receive.RTDEReceiveInterface(HOST_ESERIES)
        c = rtde_control.RTDEControlInterface(HOST_ESERIES)
        recv = [x for x in emu.recipes() if x["direction"] == "output" and len(x["names"]) > 20]
        assert len(recv[0]["names"]) == 58 and "ft_raw_wrench" in recv[0]["names"] and "NOT_FOUND" not in recv[0]["types"]
        lines = [e.data["line"] for e in emu.events.events("dashboard")]
        assert "is in remote control" in lines and "get serial number" in lines  # non-127.0.0.1, 5.11
        name, text = emu.uploaded_scripts()[0]
        sha, size = SCRIPT_SHA256["5.11"]
        assert (hashlib.sha256(text.encode()).hexdigest(), len(text)) == (sha, size), "ur_rtde's 5.11 script changed"
        ts = [r.getTimestamp()]
        target = np.array(r.getActualTCPPose())
        start = target.copy()
        t_begin = time.monotonic()
        for _ in range(250):  # 0.5 s at 500 Hz
            t_cycle = c.initPeriod()
            target[1] += 0.00005
            assert c.servoL(target.tolist(), 0.5, 0.5, 1 / 500, 0.1, 300)
            c.waitPeriod(t_cycle)
            ts.append(r.getTimestamp())
        assert c.servoStop()
        servo = emu.events.events("servoL", since=t_begin)
        assert len(servo) == 250
        assert 0.0015 < float(np.median(np.diff([e.t for e in servo]))) < 0.0025
        # RTDE streamed at 500 Hz: the controller clock moves 2 ms a packet. On loaded cores the client can
        # read every other packet (median step 4 ms was seen), so the steps are multiples of 2 ms, the
        # smallest is 2 ms (a 125 Hz CB3 stream steps 8 ms)
        steps = np.diff(np.unique(ts))
        assert float(steps.min()) == pytest.approx(0.002, abs=1e-6)
        assert np.allclose(steps / 0.002, np.round(steps / 0.002), atol=1e-3)
        assert _wait(lambda: r.getActualTCPPose()[1] - start[1] > 0.012, 1.0)
        c.stopScript()
        assert _wait(lambda: not c.isProgramRunning(), 1.0)
        assert emu.events.first("stopScript") is not None
        c.disconnect()
        r.disconnect()


def test_remote_control_off_is_refused():
    with EmulatedController(HOST_NO_REMOTE, version="5.11", remote_control=False):
        with pytest.raises(RuntimeError, match="remote control"):
            rtde_control.RTDEControlInterface(HOST_NO_REMOTE)


def test_arm_object_bridged_into_child():
    arm = KinematicArm()  # lives in this process; the controller in the child steps it
    with EmulatedController(HOST_BRIDGE, arm=arm, version=(3, 15, 0)) as emu:
        r = rtde_receive.RTDEReceiveInterface(HOST_BRIDGE)
        c = rtde_control.RTDEControlInterface(HOST_BRIDGE)
        io = rtde_io.RTDEIOInterface(HOST_BRIDGE)
        np.testing.assert_allclose(r.getActualTCPPose(), arm.tcp_pose(), atol=1e-9)
        goal = arm.tcp_pose() + np.array([0.02, 0, 0, 0, 0, 0])
        assert c.moveL(goal.tolist(), 0.25, 1.2)
        np.testing.assert_allclose(arm.tcp_pose(), goal, atol=2e-3)
        io.setStandardDigitalOut(0, True)
        assert _wait(lambda: arm.digital_out[0], 1.0)
        c.stopScript()
        for client in (c, r, io):
            client.disconnect()
        assert emu.state()["ticks"] > 0


def test_sim_task_arm_bridged_moveL_and_gripper_on_do0():
    sim = pytest.importorskip("sage_jax.sim")
    from sage_jax.runtime.emulator import SimTaskArm

    try:
        env = sim.make_env("push_buttons", seed=0, image_size=32)
        env.reset(seed=0)
    except Exception as e:  # noqa: BLE001 -- e.g. the simulator is mid-rewrite
        pytest.skip(f"sage_jax.sim.make_env('push_buttons') failed: {e}")
    arm = SimTaskArm(env)
    with EmulatedController(HOST_SIM, arm=arm, version=(3, 15, 0)):
        r = rtde_receive.RTDEReceiveInterface(HOST_SIM)
        c = rtde_control.RTDEControlInterface(HOST_SIM)
        io = rtde_io.RTDEIOInterface(HOST_SIM)
        np.testing.assert_allclose(r.getActualTCPPose(), env.tcp_pose(), atol=1e-6)
        goal = np.array(r.getActualTCPPose()) + np.array([0.0, 0.0, 0.02, 0, 0, 0])
        assert c.moveL(goal.tolist(), 0.25, 1.2)
        assert _wait(lambda: abs(env.tcp_pose()[2] - goal[2]) < 3e-3, 2.0)
        width_open = arm.gripper_width()
        io.setStandardDigitalOut(0, True)  # high = close
        assert _wait(lambda: arm.gripper_width() < width_open - 1e-3, 3.0)
        c.stopScript()
        for client in (c, r, io):
            client.disconnect()


def test_cli_dry_run_serves_until_sigterm():
    import sage_jax

    root = os.path.dirname(os.path.dirname(os.path.abspath(sage_jax.__file__)))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([root] + sys.path))
    proc = subprocess.Popen([sys.executable, "-m", "sage_jax.runtime.emulator", f"--host={HOST_CLI}", "--version=3.15"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        deadline = time.monotonic() + 15
        r = None
        while r is None and time.monotonic() < deadline:
            try:
                r = rtde_receive.RTDEReceiveInterface(HOST_CLI)
            except RuntimeError:
                time.sleep(0.1)
        assert r is not None, "CLI emulator did not come up"
        assert r.getRobotMode() == 7
        r.disconnect()
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out
    assert "emulated UR controller 3.15.0" in out
