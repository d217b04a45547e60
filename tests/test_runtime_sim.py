"""The runtime on ``--robot sim`` (the MuJoCo push_buttons scene), with the scripted oracle policy.

Integration tests: they need ``sage_jax.sim`` and skip (with the reason) if it is missing.
The fault cases that only exist on a UR controller (RTDE drop, protective/emergency stop) are in
test_runtime_emulator.py.
"""

from __future__ import annotations

import os
import signal

import pytest

from runtime_fakes import BOX_HIGH, BOX_LOW, ButtonsOraclePolicy, InjectWhen, StallableCamera, check_recording, \
    make_push_buttons_env, moving
from runtime_fakes import bounded_test  # noqa: F401  (autouse: a hard per-test time bound)
from sage_jax.runtime.camera import SimCamera
from sage_jax.runtime.runner import RunConfig, run


def _setup(tmp_path, max_duration=20.0, **policy_kw):
    from sage_jax.runtime.backends.sim import SimBackend

    env = make_push_buttons_env()
    backend = SimBackend(env, servo_frequency=125.0)
    policy = ButtonsOraclePolicy(env, lock=backend.lock, **policy_kw)
    camera = SimCamera(backend.observe, (96, 96), fps=20.0, release=env.close)
    cfg = RunConfig(robot="sim", camera="sim", max_duration=max_duration, workspace_low=BOX_LOW,
                    workspace_high=BOX_HIGH, record=str(tmp_path / "rec"), inference_budget=0.5, max_frame_age=1.0)
    # loose limits: this shared 2-core machine is often loaded; faults below go far beyond them
    return env, backend, policy, camera, cfg


def _stop_time(backend, result):
    stops = [t for t, what in backend.events if what == "servoStop"]
    assert stops, "servoStop never reached the sim arm"
    return stops[0] - result.fault_time


def test_sim_completes_push_buttons_and_records(tmp_path):
    env, backend, policy, camera, cfg = _setup(tmp_path)
    res = run(cfg, policy=policy, backend=backend, camera=camera, env=env, log=lambda *a: None)
    assert res.exit_code == 0, res.message
    assert "success, 3 stage(s) completed" in res.message
    assert env.status()[1] == 3 and not env.status()[2]
    ds = check_recording(cfg.record, min_ticks=10)
    stages = ds.read_labels(0).stage
    assert stages[0] == 0 and stages[-1] == 2  # predicted stages advance
    assert policy.calls[0] == (True, None)
    chunk_every = [s for s, _ in policy.calls[3:11]]  # after 3 warm-up steps: one chunk per 8 frames
    assert chunk_every == [True] + [False] * 7


def test_sim_inject_states_runs_one_episode_per_stage(tmp_path):
    env, backend, policy, camera, cfg = _setup(tmp_path, max_duration=0.5)
    cfg.inject_states = (0, 2)
    res = run(cfg, policy=policy, backend=backend, camera=camera, env=env, log=lambda *a: None)
    assert res.exit_code == 0, res.message
    assert len(res.episodes) == 2
    injected = {i for _, i in policy.calls[3:]}
    assert injected == {0, 2}
    ds = check_recording(cfg.record)
    assert len(ds) == 2 and [ds.load_episode(i).info["inject_stage"] for i in range(2)] == [0, 2]


def _fault_case(tmp_path, kind, exit_code, *, inject=None, **policy_kw):
    env, backend, policy, camera, cfg = _setup(tmp_path, **policy_kw)
    cfg.rt_priority = 10
    cam = StallableCamera(camera)
    timer = None
    if inject == "stall":
        timer = InjectWhen(moving(policy), cam.stall)
    elif inject in ("SIGINT", "SIGTERM"):
        timer = InjectWhen(moving(policy), lambda: os.kill(os.getpid(), getattr(signal, inject)))
    try:
        res = run(cfg, policy=policy, backend=backend, camera=cam, env=env, log=lambda *a: None)
    finally:
        if timer is not None:
            timer.cancel()
    assert res.fault_kind == kind, res.message
    assert res.exit_code == exit_code and res.message.startswith(f"[{kind}]")
    dt_stop = _stop_time(backend, res)
    # within one control period (0.1 s); typically within one servo period (8 ms) -- this shared 2-core
    # machine is often loaded, so the bound asserted is the control period
    assert 0 <= dt_stop <= 1.0 / policy.spec.fps, dt_stop
    check_recording(cfg.record)
    return res, cam


def test_sim_fault_camera_stall(tmp_path):
    res, cam = _fault_case(tmp_path, "camera_stale", 6, inject="stall")
    # detected within one control period of the frame becoming too old (--max_frame_age 1.0 s)
    assert res.fault_time - (cam._stalled.timestamp + 1.0) < 0.1


def test_sim_fault_inference_over_budget(tmp_path):
    _fault_case(tmp_path, "inference_over_budget", 7, slow_at_step=15, slow_latency=2.0)


def test_sim_fault_nan_target(tmp_path):
    _fault_case(tmp_path, "non_finite_target", 8, nan_at_chunk=2)


def test_sim_fault_out_of_workspace(tmp_path):
    _fault_case(tmp_path, "out_of_workspace", 9, offset_at_chunk=2)


@pytest.mark.parametrize("sig,code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_sim_fault_signal(tmp_path, sig, code):
    _fault_case(tmp_path, sig.lower(), code, inject=sig)


def test_sim_flag_errors_are_clear(tmp_path):
    env, backend, policy, camera, cfg = _setup(tmp_path)
    cfg.inject_states = (5,)
    res = run(cfg, policy=policy, backend=backend, camera=camera, env=env, log=lambda *a: None)
    assert res.exit_code == 2 and "--inject_states" in res.message
    for field, value, flag in (("guidance_scale", -0.5, "--guidance_scale"), ("inference_steps", 0, "--inference_steps"),
                               ("weights_dtype", "float16", "--weights_dtype"),
                               ("guidance_min_noise", 1.0, "--guidance_min_noise")):
        env, backend, policy, camera, cfg = _setup(tmp_path)
        setattr(cfg, field, value)
        res = run(cfg, policy=policy, backend=backend, camera=camera, env=env, log=lambda *a: None)
        assert res.exit_code == 2 and flag in res.message, res.message


CRASH_SCRIPT = r"""
import sys
sys.path.insert(0, {tests!r})
from runtime_fakes import BOX_HIGH, BOX_LOW, ButtonsOraclePolicy, make_push_buttons_env
from sage_jax.runtime.backends.sim import SimBackend
from sage_jax.runtime.camera import SimCamera
from sage_jax.runtime.runner import RunConfig, run
env = make_push_buttons_env()
backend = SimBackend(env, servo_frequency=125.0)
policy = ButtonsOraclePolicy(env, lock=backend.lock)
camera = SimCamera(backend.observe, (96, 96), fps=20.0, release=env.close)
cfg = RunConfig(robot="sim", camera="sim", max_duration=60, workspace_low=BOX_LOW, workspace_high=BOX_HIGH,
                record={rec!r}, inference_budget=0.5, max_frame_age=1.0)
print("running", flush=True)
run(cfg, policy=policy, backend=backend, camera=camera, env=env, log=lambda *a: None)
"""


def test_sim_recording_survives_sigkill_and_is_recovered(tmp_path):
    """kill -9 mid-episode: every tick already written is recovered into the dataset on the next start."""
    import subprocess
    import sys
    import time

    from sage_jax.runtime.recorder import PENDING, EpisodeRecorder

    rec = tmp_path / "rec"
    tests = os.path.dirname(os.path.abspath(__file__))
    script = CRASH_SCRIPT.format(tests=tests, rec=str(rec))
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         cwd=os.path.dirname(tests))
    try:
        deadline = time.monotonic() + 60
        ticks = []
        while time.monotonic() < deadline and len(ticks) < 15:
            time.sleep(0.1)
            ticks = list((rec / PENDING).glob("*/tick_*.npz")) if (rec / PENDING).exists() else []
            assert p.poll() is None, p.stdout.read()
        assert len(ticks) >= 15, "the run did not record"
        p.kill()
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    on_disk = len(list((rec / PENDING).glob("*/tick_*.npz")))
    r = EpisodeRecorder(rec, task="push_buttons", fps=10.0, stage_names=("press_yellow", "press_pink", "press_blue"),
                        cameras={"camera0": (96, 96, 3)}, log=lambda *a: None)
    assert r.recovered == ["episode_000000"]
    ds = check_recording(rec)
    assert ds.lengths[0] == on_disk
    assert ds.load_episode(0).info["recovered"] is True


def test_sim_overlapping_chunks_with_temporal_ensembling(tmp_path):
    env, backend, policy, camera, cfg = _setup(tmp_path, max_duration=1.6)
    cfg.steps_per_chunk, cfg.temporal_ensemble, cfg.record = 2, 0.1, None
    res = run(cfg, policy=policy, backend=backend, camera=camera, env=env, log=lambda *a: None)
    assert res.exit_code == 0, res.message
    ep = res.episodes[0]
    assert ep["chunks"] >= ep["ticks"] // 2 - 1 and ep["chunks"] >= 5
    assert [s for s, _ in policy.calls[3:9]] == [True, False] * 3
