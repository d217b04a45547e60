"""The ``ur5`` backend end to end: the real ur_rtde 1.6.5 client against the emulated UR controller
(``sage_jax.runtime.emulator``) on loopback, its arm being the MuJoCo push_buttons scene, and the
camera rendering that same scene (``--camera sim``).

Integration tests: they need ``sage_jax.runtime.emulator`` and ``sage_jax.sim`` and skip (with the
reason) only if those packages are missing.  Each test uses its own loopback address, since the
controller ports are fixed.

"Time to stop" below is measured on the controller's event log (time.monotonic of the same process):
from the fault (injection, or the moment the condition became true) to the ``servoStop`` the
controller received.  For faults where no command can reach the controller (connection dropped,
protective/emergency stop: ur_rtde refuses to send) the test checks that the runtime *attempted*
servoStop within one servo period and that the controller itself holds the arm.
"""

from __future__ import annotations

import itertools
import os
import signal
import time

import numpy as np
import pytest

from runtime_fakes import BOX_HIGH, BOX_LOW, ButtonsOraclePolicy, InjectWhen, StallableCamera, check_recording, \
    make_push_buttons_env, moving
from runtime_fakes import bounded_test  # noqa: F401  (autouse: a hard per-test time bound)
from sage_jax.runtime.camera import SimCamera
from sage_jax.runtime.runner import RunConfig, run

emu = pytest.importorskip("sage_jax.runtime.emulator", reason="the emulated UR controller is not there yet")
if not hasattr(emu, "EmulatedController") or not hasattr(emu, "SimTaskArm"):
    pytest.skip("sage_jax.runtime.emulator lacks EmulatedController/SimTaskArm", allow_module_level=True)

_hosts = itertools.count(20)


def _host() -> str:
    return f"127.0.0.{next(_hosts) + 10 * (os.getpid() % 10)}"


class Rig:
    """One emulated controller + sim scene + oracle policy + sim camera on a fresh loopback address."""

    def __init__(self, tmp_path, *, version=(3, 15, 0), max_duration=25.0, **policy_kw):
        self.host = _host()
        self.env = make_push_buttons_env()
        self.arm = emu.SimTaskArm(self.env)
        self.em = emu.EmulatedController(self.host, arm=self.arm, version=version)
        self.em.start()
        self.policy = ButtonsOraclePolicy(self.env, lock=self.arm.lock, **policy_kw)
        self.camera = StallableCamera(SimCamera(self.arm.observe, (96, 96), fps=20.0, release=self.env.close))
        self.cfg = RunConfig(robot="ur5", robot_ip=self.host, camera="sim", max_duration=max_duration,
                             workspace_low=BOX_LOW, workspace_high=BOX_HIGH, record=str(tmp_path / "rec"),
                             pacing="rtde", watchdog_hz=2.0, rt_priority=10, inference_budget=0.5,
                             max_frame_age=1.0)
        # loose limits: this shared 2-core CI machine (load average often 5-10) sometimes stalls a
        # process for >100 ms; the limits themselves are tested with faults far beyond them
        self.period = 1.0 / self.em.frequency

    def run(self, action=None, steps: int = 10):
        """Run; ``action`` fires once the policy loop has made ``steps`` steps (the arm is moving)."""
        timer = InjectWhen(moving(self.policy, steps), action) if action is not None else None
        try:
            self.res = run(self.cfg, policy=self.policy, camera=self.camera, env=self.env, emulator=self.em,
                           log=lambda *a: None)
        finally:
            if timer is not None:
                timer.cancel()
        self.t_inject = timer.t if timer is not None else None
        return self.res  # the controller keeps running (its event log is read) until the fixture stops it

    def servo_stop_after(self, t0):
        ev = self.em.events.first("servoStop", since=t0)
        return None if ev is None else ev.t - t0

    def assert_shutdown_order(self):
        kinds = [e.kind for e in self.em.events.events(["servoStop", "stopScript"])]
        if "stopScript" in kinds and "servoStop" in kinds:
            assert kinds.index("servoStop") < kinds.index("stopScript"), kinds


@pytest.fixture
def rig_factory(tmp_path):
    rigs = []

    def make(**kw):
        r = Rig(tmp_path, **kw)
        rigs.append(r)
        return r

    yield make
    for r in rigs:
        try:
            r.em.stop()
        except RuntimeError as e:  # the arm bridge reports errors at stop
            pytest.fail(f"emulator stop: {e}")


def test_ur5_emulator_completes_push_buttons(rig_factory):
    rig = rig_factory()
    res = rig.run()
    assert res.exit_code == 0, res.message
    assert "success, 3 stage(s) completed" in res.message
    assert rig.env.status()[1] == 3
    assert rig.em.events.count("servoL") > 100  # the arm was driven through servoL, via ur_rtde
    assert rig.em.events.first("servoStop") is not None
    rig.assert_shutdown_order()
    # the gripper (closed to press) went through RTDEIOInterface digital output 0
    levels = [bool(e.data.get("level")) for e in rig.em.events.events("digital_out") if e.data.get("index") == 0]
    assert True in levels and False in levels, levels
    ds = check_recording(rig.cfg.record, min_ticks=10)
    assert ds.read_labels(0).stage[-1] == 2
    # every target the controller received was inside the box
    poses = np.array([e.data["pose"] for e in rig.em.events.events("servoL")])
    assert np.all(poses[:, :3] >= np.array(BOX_LOW) - 1e-9) and np.all(poses[:, :3] <= np.array(BOX_HIGH) + 1e-9)


def test_ur5_emulator_dry_run_never_moves(rig_factory):
    rig = rig_factory(max_duration=1.0)
    rig.cfg.dry_run = True
    pose0 = rig.arm.tcp_pose()
    res = rig.run()
    assert res.exit_code == 0, res.message
    assert rig.em.events.count("servoL") == 0 and rig.em.events.count("moveL") == 0
    np.testing.assert_allclose(rig.arm.tcp_pose(), pose0, atol=1e-6)


def _check_fault(rig, kind, code):
    res = rig.res
    assert res.fault_kind == kind, res.message
    assert res.exit_code == code and res.message.startswith(f"[{kind}]"), res.message
    check_recording(rig.cfg.record)
    rig.assert_shutdown_order()


CONTROL_PERIOD = 0.1  # the policy's control period (10 Hz)


def _assert_stopped_within_period(rig, t_fault):
    """servoStop reached the controller within one control period (typically within one servo period;
    the measured value is in res/TIMES for the report)."""
    dt = rig.servo_stop_after(t_fault)
    res = rig.res
    assert dt is not None, (
        f"servoStop never reached the controller: fault at {t_fault}, servoStop sent at {res.stop_sent_at} "
        f"(returned {res.stop_ack}); controller events: "
        f"{[(round(e.t - t_fault, 4), e.kind) for e in rig.em.events.events(['servoStop', 'stopScript', 'program_stopped', 'watchdog_fired', 'protective_stop'])]}")
    assert dt <= CONTROL_PERIOD, f"servoStop reached the controller {1e3 * dt:.1f} ms after the fault"
    _note(rig, dt)
    return dt


TIMES: dict = {}


def _note(rig, dt, reached=True):
    res = rig.res
    TIMES[res.fault_kind] = {"time_to_stop_ms": round(1e3 * dt, 2), "servoStop_reached_controller": reached,
                             "servoStop_returned": res.stop_ack, "exit_code": res.exit_code, "message": res.message,
                             "shutdown": res.shutdown, "servo_period_ms": round(1e3 * rig.period, 2)}


def test_ur5_fault_camera_stall(rig_factory):
    rig = rig_factory()
    rig.run(rig.camera.stall)
    _check_fault(rig, "camera_stale", 6)
    t_stale = rig.camera._stalled.timestamp + rig.cfg.max_frame_age  # the moment the frame became too old
    _assert_stopped_within_period(rig, t_stale)


def test_ur5_fault_inference_over_budget(rig_factory):
    rig = rig_factory(slow_at_step=12, slow_latency=2.0)
    rig.run()
    _check_fault(rig, "inference_over_budget", 7)
    _assert_stopped_within_period(rig, rig.res.fault_time)


def test_ur5_fault_nan_target(rig_factory):
    rig = rig_factory(nan_at_chunk=2)
    rig.run()
    _check_fault(rig, "non_finite_target", 8)
    _assert_stopped_within_period(rig, rig.res.fault_time)
    poses = np.array([e.data["pose"] for e in rig.em.events.events("servoL")])
    assert np.all(np.isfinite(poses)), "a NaN target reached the controller"


def test_ur5_fault_out_of_workspace(rig_factory):
    rig = rig_factory(offset_at_chunk=2)
    rig.run()
    _check_fault(rig, "out_of_workspace", 9)
    _assert_stopped_within_period(rig, rig.res.fault_time)
    poses = np.array([e.data["pose"] for e in rig.em.events.events("servoL")])
    assert np.all(poses[:, 2] <= BOX_HIGH[2] + 1e-9)


@pytest.mark.parametrize("sig,code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_ur5_fault_signal(rig_factory, sig, code):
    rig = rig_factory()
    rig.run(lambda: os.kill(os.getpid(), getattr(signal, sig)))
    _check_fault(rig, sig.lower(), code)
    _assert_stopped_within_period(rig, rig.t_inject)


def _assert_attempted_and_held(rig):
    """No command can reach the controller: the runtime must have tried servoStop at once, and the
    controller must hold the arm (it stopped it itself)."""
    res = rig.res
    assert res.stop_sent_at is not None
    assert res.stop_sent_at - rig.t_inject <= CONTROL_PERIOD, res.stop_sent_at - rig.t_inject
    _note(rig, res.stop_sent_at - rig.t_inject, reached=False)
    p0 = rig.arm.tcp_pose()
    time.sleep(0.1)
    np.testing.assert_allclose(rig.arm.tcp_pose(), p0, atol=1e-4)


def test_ur5_fault_protective_stop(rig_factory):
    rig = rig_factory()
    rig.run(rig.em.trigger_protective_stop)
    _check_fault(rig, "protective_stop", 4)
    _assert_attempted_and_held(rig)


def test_ur5_fault_emergency_stop(rig_factory):
    rig = rig_factory()
    rig.run(rig.em.trigger_emergency_stop)
    _check_fault(rig, "emergency_stop", 5)
    _assert_attempted_and_held(rig)


def test_ur5_fault_connection_drop(rig_factory):
    rig = rig_factory()
    rig.run(rig.em.drop_connections)
    _check_fault(rig, "connection_lost", 3)
    res = rig.res
    # Detected on the next cycle(s): the servo loop's servoStop, or, when the servo process is blocked
    # inside ur_rtde's own reconnect (it happens about 1 run in 8), the policy process's receive interface
    # (nothing can reach the controller then; its watchdog, asserted below, stops the arm).
    detected = res.stop_sent_at if res.stop_sent_at is not None else res.fault_time
    assert detected - rig.t_inject <= CONTROL_PERIOD
    _note(rig, detected - rig.t_inject, reached=False)
    # the controller side: the script's watchdog (setWatchdog) stops the program without packages
    fired = rig.em.events.first(["watchdog_fired", "program_stopped"], since=rig.t_inject)
    assert fired is not None, "the controller never stopped the arm after the drop"
    # ur_rtde 1.6.5's RTDEIOInterface would abort the process in its destructor on the dead socket:
    # close it properly now that the controller takes connections again
    from sage_jax.runtime.backends import ur5

    rig.em.allow_connections()
    assert ur5.release_dead_interfaces() == 0


@pytest.fixture(scope="module", autouse=True)
def _fault_table():
    """Write the measured times to stop to $SAGE_JAX_FAULT_TABLE (JSON) for the report."""
    yield
    path = os.environ.get("SAGE_JAX_FAULT_TABLE")
    if path:
        import json

        with open(path, "w") as f:
            json.dump(TIMES, f, indent=1)


def test_ur5_emulator_eseries_streams_at_500hz(rig_factory):
    rig = rig_factory(version=(5, 11, 0), max_duration=1.5)
    rig.cfg.servo_frequency = 0.0  # from the controller (getStepTime): 500 Hz on e-Series
    t0 = time.monotonic()
    res = rig.run()
    assert res.exit_code == 0, res.message
    n = rig.em.events.count("servoL", since=t0)
    assert n > 0.6 * 500 * 1.5, f"only {n} servoL packages in 1.5 s at 500 Hz"
    assert np.median(res.servo_periods_ms) == pytest.approx(2.0, abs=0.3)


def test_ur5_emulate_flag_starts_its_own_controller(tmp_path):
    env = make_push_buttons_env()
    policy = ButtonsOraclePolicy(env)
    host = _host()
    cfg = RunConfig(robot="ur5", robot_ip=host, camera="sim", emulate=True, max_duration=1.0,
                    workspace_low=BOX_LOW, workspace_high=BOX_HIGH, record=str(tmp_path / "rec"), watchdog_hz=2.0)
    res = run(cfg, policy=policy, env=env, log=lambda *a: None)
    assert res.exit_code == 0, res.message
    assert any(s.startswith("stopScript") for s in res.shutdown), res.shutdown
    check_recording(cfg.record)


_POLICY_PROCESS = r"""
import sys, time
import numpy as np
from sage_jax.runtime.safety import SafetyLimits
from sage_jax.runtime.servo_process import UR5ProcessBackend
from sage_jax.runtime.supervisor import Supervisor
host, low, high = sys.argv[1], eval(sys.argv[2]), eval(sys.argv[3])
backend = UR5ProcessBackend(host, watchdog_hz=2.0)
backend.connect()
servo = backend.servo_loop(SafetyLimits(low, high), Supervisor())
state = backend.state()
servo.start(np.concatenate([state.tcp_pose, [0.08]]))
print("streaming", flush=True)
time.sleep(60)
"""


def test_ur5_servo_process_stops_the_arm_when_the_policy_process_is_killed(tmp_path):
    """kill -9 of the policy process: its servo process sees EOF on its command pipe, sends servoStop,
    stops the control script and disconnects -- nothing is left streaming to the arm."""
    import subprocess
    import sys

    host = _host()
    em = emu.EmulatedController(host, arm="kinematic").start()
    try:
        proc = subprocess.Popen([sys.executable, "-c", _POLICY_PROCESS, host, repr(BOX_LOW), repr(BOX_HIGH)],
                                stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip() == "streaming"
            assert em.events.wait_for("servoL", timeout=10.0) is not None, "the servo process never streamed"
            time.sleep(0.3)
            t_kill = time.monotonic()
            proc.kill()
            proc.wait(5.0)
        finally:
            if proc.poll() is None:
                proc.kill()
        stop = em.events.wait_for("servoStop", timeout=5.0, since=t_kill)
        assert stop is not None, "no servoStop reached the controller after the policy process was killed"
        assert stop.t - t_kill < 0.5, f"servoStop {1e3 * (stop.t - t_kill):.0f} ms after the kill"
        assert em.events.wait_for("stopScript", timeout=5.0, since=t_kill) is not None
        n_after = em.events.count("servoL", since=stop.t + 0.05)
        assert n_after == 0, f"{n_after} servoL packages after servoStop"
    finally:
        em.stop()
