"""Unit tests of the runtime pieces (no sockets, no sim): interpolation, safety, recorder, camera resize."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sage_jax.data.dataset import Dataset
from sage_jax.runtime import interpolation as itp
from sage_jax.runtime import safety
from sage_jax.runtime.camera import to_policy_input
from sage_jax.runtime.policy_loop import _Ensembler
from sage_jax.runtime.recorder import PENDING, EpisodeRecorder
from sage_jax.runtime.safety import RuntimeFault, SafetyLimits
from runtime_fakes import bounded_test  # noqa: F401  (autouse: a hard per-test time bound)

LIMITS = SafetyLimits((-1, -1, 0), (1, 1, 1), max_pos_speed=0.25, max_rot_speed=0.6)


def test_rotvec_quat_roundtrip_and_slerp_midpoint():
    rng = np.random.default_rng(0)
    for _ in range(50):
        rv = rng.normal(size=3)
        rv *= min(1.0, 3.0 / np.linalg.norm(rv))
        np.testing.assert_allclose(itp.quat_to_rotvec(itp.rotvec_to_quat(rv)), rv, atol=1e-9)
    a, b = np.zeros(3), np.array([0, 0, 1.0])
    mid = itp.quat_to_rotvec(itp.slerp(itp.rotvec_to_quat(a), itp.rotvec_to_quat(b), 0.5))
    np.testing.assert_allclose(mid, [0, 0, 0.5], atol=1e-9)
    assert itp.rotation_distance(a, b) == pytest.approx(1.0)


def test_trajectory_interpolates_and_holds_outside():
    p0 = np.array([0, 0, 0, 0, 0, 0, 0.08])
    p1 = np.array([0.1, 0, 0, 0, 0, 0.4, 0.0])
    tr = itp.PoseTrajectory([1.0, 2.0], [p0, p1])
    np.testing.assert_allclose(tr(0.0), p0)
    np.testing.assert_allclose(tr(3.0), p1)
    np.testing.assert_allclose(tr(1.5), [0.05, 0, 0, 0, 0, 0.2, 0.04], atol=1e-9)


def test_replace_tail_drops_past_keeps_current_and_caps_speed():
    tr = itp.PoseTrajectory.hold(np.zeros(7), 0.0)
    far = np.array([1.0, 0, 0, 0, 0, 0, 0])  # 1 m: needs 4 s at 0.25 m/s
    new = tr.replace_tail([0.5, 1.0, 1.1], [far * 0.01, far * 0.02, far], now=0.7, max_pos_speed=0.25,
                          max_rot_speed=0.6)
    assert new.times[0] == pytest.approx(0.7)
    assert len(new.times) == 3  # the waypoint at 0.5 (before now) was dropped
    speeds = np.linalg.norm(np.diff(new.poses[:, :3], axis=0), axis=1) / np.diff(new.times)
    assert np.all(speeds <= 0.25 + 1e-9)


def test_safety_rejects_non_finite_and_far_targets_clamps_near_ones():
    with pytest.raises(RuntimeFault) as e:
        safety.clamp_to_workspace([np.nan, 0, 0.5, 0, 0, 0, 0], LIMITS, "t")
    assert e.value.kind == "non_finite_target" and e.value.exit_code == 8
    with pytest.raises(RuntimeFault) as e:
        safety.clamp_to_workspace([0, 0, 1.5, 0, 0, 0, 0], LIMITS, "t")
    assert e.value.kind == "out_of_workspace" and "workspace box" in str(e.value)
    out = safety.clamp_to_workspace([0, 0, 1.03, 0, 0, 0, 0.5], LIMITS, "t")
    assert out[2] == 1.0 and out[6] == LIMITS.gripper_max


def test_clamp_step_limits_speed():
    prev = np.zeros(7)
    out = safety.clamp_step(prev, np.array([0.1, 0, 0, 0, 0, 0.5, 0]), 0.008, LIMITS)
    assert np.linalg.norm(out[:3]) <= 0.25 * 1.05 * 0.008 + 1e-12
    assert itp.rotation_distance(prev[3:6], out[3:6]) <= 0.6 * 1.05 * 0.008 + 1e-9


def test_limits_from_flags_and_checkpoint(tmp_path):
    with pytest.raises(ValueError, match="--workspace_low"):
        safety.merge_limits(None)
    (tmp_path / "runtime.json").write_text(json.dumps({"safety": {"workspace_low": [0, 0, 0],
                                                                  "workspace_high": [1, 1, 1],
                                                                  "max_pos_speed": 0.1}}))
    base = safety.load_checkpoint_limits(tmp_path)
    lim = safety.merge_limits(base, workspace_high=(2, 2, 2), max_pos_speed=None)
    assert lim.workspace_high == (2, 2, 2) and lim.max_pos_speed == 0.1
    (tmp_path / "runtime.json").write_text(json.dumps({"safety": {"workspace_low": [0, 0, 0], "boxx": 1}}))
    with pytest.raises(ValueError, match="boxx"):
        safety.load_checkpoint_limits(tmp_path)
    with pytest.raises(ValueError, match="--workspace_low"):
        safety.parse_floats("1 2", 3, "workspace_low")


def test_an_ensembles_members_must_bring_the_same_limits(tmp_path):
    from types import SimpleNamespace

    from sage_jax.runtime.runner import RunConfig, _limits

    robot = {"workspace_low": [0, 0, 0], "workspace_high": [1, 1, 1], "max_linear_speed": 0.2}
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    policy = SimpleNamespace(robot_limits=robot, member_robot_limits=[robot, dict(robot)])
    lim = _limits(RunConfig(checkpoint=f"{a},{b}", robot="ur5"), policy)
    assert lim.workspace_high == (1, 1, 1) and lim.max_pos_speed == 0.2  # both members' config.robot
    policy.member_robot_limits[1] = {**robot, "max_linear_speed": 0.5}
    with pytest.raises(ValueError, match=r"ensemble member .*b brings other safety limits(.|\n)*max_pos_speed=0.5"):
        _limits(RunConfig(checkpoint=f"{a},{b}", robot="ur5"), policy)
    policy.member_robot_limits[1] = robot  # the same config.robot, but b's runtime.json sets another box
    (b / "runtime.json").write_text(json.dumps({"safety": {"workspace_low": [0, 0, 0], "workspace_high": [2, 2, 2]}}))
    with pytest.raises(ValueError, match=r"member .*b brings other(.|\n)*workspace_high=\(2.0, 2.0, 2.0\)"):
        _limits(RunConfig(checkpoint=f"{a},{b}", robot="ur5"), policy)
    (a / "runtime.json").write_text((b / "runtime.json").read_text())  # both now: the runtime.json's limits
    assert _limits(RunConfig(checkpoint=f"{a},{b}", robot="ur5"), policy).workspace_high == (2, 2, 2)


def test_to_policy_input_center_crops_then_resizes():
    img = np.zeros((480, 640, 3), np.uint8)
    img[:, 80:560] = 255  # the centre 480x480 square is white, the side bands black
    out = to_policy_input(img, (96, 96, 3))
    assert out.shape == (96, 96, 3) and out.dtype == np.uint8
    assert out.min() == 255  # the crop removed the black bands


def test_temporal_ensemble_averages_overlaps():
    ens = _Ensembler(0.0)  # equal weights
    a = np.zeros((4, 7))
    b = np.ones((4, 7)) * 0.2
    b[:, 3:6] = 0
    ens.add(0, a)
    out = ens.add(2, b)  # ticks 2,3 overlap with a's rows 2,3
    np.testing.assert_allclose(out[:2, :3], 0.1)
    np.testing.assert_allclose(out[2:, :3], 0.2)


def _spec_kw():
    return dict(task="push_buttons", fps=10.0, stage_names=("a", "b", "c"), cameras={"camera0": (8, 8, 3)})


def test_recorder_finalises_and_recovers_after_a_crash(tmp_path):
    rec = EpisodeRecorder(tmp_path, **_spec_kw(), log=lambda *_: None)
    rec.begin({"seed": 1})
    for t in range(5):
        rec.add(np.full((8, 8, 3), t, np.uint8), np.zeros(7), np.ones(7) * t, np.eye(3)[t % 3] * 0.9)
    assert rec.end({"end_reason": "test"}) == "episode_000000"
    # a crash mid-episode: ticks are on disk, end() never called
    rec.begin({"seed": 2})
    for t in range(3):
        rec.add(np.zeros((8, 8, 3), np.uint8), np.zeros(7), np.zeros(7), np.array([0.1, 0.8, 0.1]))
    (tmp_path / PENDING).exists()
    rec2 = EpisodeRecorder(tmp_path, **_spec_kw(), log=lambda *_: None)
    assert rec2.recovered == ["episode_000001"]
    ds = Dataset.open(tmp_path)
    ds.validate()
    assert ds.lengths == [5, 3]
    ep = ds.load_episode(1)
    assert ep.info["recovered"] is True and ep.info["seed"] == 2
    lab = ds.read_labels(0)
    assert lab.source == "auto" and lab.stage.tolist() == [0, 1, 2, 0, 1]
    assert not any((tmp_path / PENDING).iterdir())


def test_recorder_refuses_a_dataset_of_another_task(tmp_path):
    EpisodeRecorder(tmp_path, **_spec_kw(), log=lambda *_: None)
    kw = _spec_kw()
    kw["task"] = "sort_blocks"
    with pytest.raises(ValueError, match="--record"):
        EpisodeRecorder(tmp_path, **kw, log=lambda *_: None)


class _FakeIO:
    def __init__(self, ok=True):
        self.calls, self.ok = [], ok

    def setStandardDigitalOut(self, pin, level):
        self.calls.append(("std", pin, level))
        return self.ok

    def setToolDigitalOut(self, pin, level):
        self.calls.append(("tool", pin, level))
        return self.ok


class _FakeReceive:
    def __init__(self, io):
        self.io = io

    def getDigitalOutState(self, bit):
        levels = [lv for kind, pin, lv in self.io.calls if (pin + (16 if kind == "tool" else 0)) == bit]
        return levels[-1] if levels else False


def test_digital_output_gripper_sends_only_on_change_and_reads_back():
    from sage_jax.runtime.gripper import DigitalOutputGripper

    io = _FakeIO()
    g = DigitalOutputGripper(io, _FakeReceive(io), pin=3, open_width=0.08, closed_width=0.0)
    for w in (0.08, 0.07, 0.01, 0.0, 0.0, 0.08):
        g.command(w)
    assert io.calls == [("std", 3, False), ("std", 3, True), ("std", 3, False)]
    assert g.width() == 0.08
    g.command(0.0)
    assert g.width() == 0.0
    bad = DigitalOutputGripper(_FakeIO(ok=False), None, pin=0)
    with pytest.raises(RuntimeFault) as e:
        bad.command(0.0)
    assert e.value.kind == "command_failed"
    with pytest.raises(ValueError, match="--gripper_do"):
        DigitalOutputGripper(io, None, pin=9)


def test_opencv_camera_reads_a_video_file_resizes_and_goes_stale(tmp_path):
    import cv2
    import time

    from sage_jax.runtime.camera import OpenCVCamera

    path = str(tmp_path / "clip.avi")
    w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (160, 120))
    assert w.isOpened()
    for t in range(20):
        frame = np.zeros((120, 160, 3), np.uint8)
        frame[:, :, 2] = 200  # red in BGR
        w.write(frame)
    w.release()
    cam = OpenCVCamera(path, (32, 32)).start(timeout=5)
    try:
        f = cam.latest()
        assert f.image.shape == (32, 32, 3) and f.image.dtype == np.uint8
        assert f.image[..., 0].mean() > 150 and f.image[..., 2].mean() < 50  # converted to RGB
        deadline = time.monotonic() + 5
        while cam.error is None and time.monotonic() < deadline:  # the file ends: a read fails
            time.sleep(0.01)
        assert cam.error is not None and cam.age() > 0
    finally:
        cam.stop()
    with pytest.raises(RuntimeError, match="--camera"):
        OpenCVCamera(str(tmp_path / "missing.avi"), (32, 32)).start(timeout=2)


def test_servo_process_shutdown_has_a_deadline():
    """A backend whose disconnect never returns (ur_rtde's, once the controller has gone) cannot keep the
    servo process alive: the shutdown is abandoned at the deadline and reported."""
    import threading
    import time

    from sage_jax.runtime.servo_process import SHUTDOWN_DEADLINE_S, shutdown_within

    class Backend:
        def __init__(self, hang):
            self.hang, self.released = hang, threading.Event()

        def shutdown(self):
            if self.hang:
                self.released.wait()  # blocks until the test lets go
            return ["servoStop=True", "control.disconnect"]

    stuck = Backend(hang=True)
    t0 = time.monotonic()
    done, finished = shutdown_within(stuck, 0.3)
    assert not finished and 0.3 <= time.monotonic() - t0 < 2.0
    assert len(done) == 1 and "unfinished after 0.3 s" in done[0]
    stuck.released.set()
    assert shutdown_within(Backend(hang=False), 0.3) == (["servoStop=True", "control.disconnect"], True)

    class Broken:
        def shutdown(self):
            raise OSError("socket closed")

    done, finished = shutdown_within(Broken(), 0.3)
    assert finished and done == ["shutdown failed: OSError: socket closed"]
    assert SHUTDOWN_DEADLINE_S < 15.0  # under the policy process's wait for the shutdown report
