"""The runtime with a real trained checkpoint (``sage_jax.policy.Policy``), through the CLI.

Slow integration tests: training even a tiny checkpoint costs ~2 minutes of compile on this 2-core
CPU, so they run only with ``SAGE_JAX_SLOW=1`` (a fixture then collects 2 push_buttons expert
episodes and trains configs/tiny.py for 2 steps) or ``SAGE_JAX_RUNTIME_CHECKPOINT=DIR`` (use that
checkpoint).  A checkpoint this small does not solve push_buttons: these tests prove the real
Policy runs in the loop on both backends (compiled at load, warmed up, chunks scheduled, recorded,
clean exit), not task success -- that is shown with the scripted oracle in test_runtime_sim.py
and test_runtime_emulator.py.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import pytest

from runtime_fakes import bounded_test, check_recording  # noqa: F401  (bounded_test: autouse time bound)

TEST_TIMEOUT_S = 600.0  # per test (the checkpoint fixture trains before the bound starts)
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    given = os.environ.get("SAGE_JAX_RUNTIME_CHECKPOINT")
    if given:
        return given
    if os.environ.get("SAGE_JAX_SLOW") != "1":
        pytest.skip("training a tiny checkpoint takes ~2 min on this CPU: set SAGE_JAX_SLOW=1 or "
                    "SAGE_JAX_RUNTIME_CHECKPOINT=DIR to run")
    pytest.importorskip("sage_jax.policy", reason="sage_jax.policy is not there yet")
    from sage_jax.sim.collect_lib import collect
    from sage_jax.training.loop import train_and_evaluate

    root = tmp_path_factory.mktemp("ckpt")
    collect("push_buttons", 2, root / "data", workers=1, image_size=96, seed=0)
    spec = importlib.util.spec_from_file_location("tiny", os.path.join(ROOT, "configs", "tiny.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    c = mod.get_config()
    c.dataset = str(root / "data")
    c.train.steps = 2
    c.train.checkpoint_every = 2
    c.train.eval_episodes = 0
    train_and_evaluate(c, str(root / "work"))
    return str(root / "work")


def _cli(*args, timeout=420):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", "sage_jax.run_robot", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("robot", ["sim", "ur5"])
def test_checkpoint_runs_in_the_loop(checkpoint, tmp_path, robot):
    rec, summary = tmp_path / "rec", tmp_path / "summary.json"
    args = ["--checkpoint", checkpoint, "--robot", robot, "--camera", "sim", "--max_duration", "3",
            "--sim_task", "push_buttons", "--record", str(rec), "--summary_json", str(summary),
            "--watchdog_hz", "2", "--inference_budget", "0.5", "--max_frame_age", "1.0"]
    if robot == "ur5":
        args += ["--robot_ip", "127.0.0.77", "--emulate"]
    p = _cli(*args)
    out = p.stdout + p.stderr
    assert p.returncode == 0, out[-3000:]
    assert "warm-up: policy step" in out
    s = json.loads(summary.read_text())
    assert s["episodes"][0]["chunks"] >= 2
    check_recording(rec, min_ticks=5)
