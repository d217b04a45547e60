"""A trained checkpoint completes push_buttons through the runtime: on the emulated UR controller via
the unmodified ur_rtde 1.6.5 client (``--robot ur5 --emulate``) and on the sim backend (``--robot sim``).

The checkpoint is ``tests/fixtures/push_buttons_scene0``: a small SAGE trained by
``python launch/make_runtime_fixture.py`` on expert demonstrations of one fixed scene (its
``fixture.json`` names it: ``push_buttons:scattered``, scene seed 0), which it solved in closed loop before
it was written. Training one that generalises over scenes takes ~45 min here, too long for a test set-up;
set ``SAGE_JAX_SOLVING_CHECKPOINT=DIR`` (and ``SAGE_JAX_SOLVING_TASK=NAME``, ``SAGE_JAX_SOLVING_SCENE=SEED``)
to run these tests with any checkpoint that solves push_buttons, e.g. the one ``launch/paper_table.sh``
trains.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from runtime_fakes import bounded_test, check_recording  # noqa: F401  (bounded_test: autouse time bound)

TEST_TIMEOUT_S = 300.0
ROOT = Path(__file__).resolve().parent.parent
FIXTURE = ROOT / "tests" / "fixtures" / "push_buttons_scene0"


@pytest.fixture(scope="module")
def solving_checkpoint():
    given = os.environ.get("SAGE_JAX_SOLVING_CHECKPOINT")
    if given:
        return (given, os.environ.get("SAGE_JAX_SOLVING_TASK", "push_buttons"),
                int(os.environ.get("SAGE_JAX_SOLVING_SCENE", "0")))
    if not (FIXTURE / "checkpoints").is_dir():
        pytest.skip(f"no solving checkpoint: {FIXTURE} is missing (make it with `python launch/make_runtime_fixture.py`) "
                    f"and SAGE_JAX_SOLVING_CHECKPOINT is not set")
    made = json.loads((FIXTURE / "fixture.json").read_text())
    return str(FIXTURE), made["task"], int(made["scene_seed"])


def _run_robot(*args, timeout=240):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", "sage_jax.run_robot", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("robot", ["ur5", "sim"])
def test_trained_checkpoint_completes_push_buttons(solving_checkpoint, tmp_path, robot):
    ckpt, task, scene = solving_checkpoint
    rec, summary = tmp_path / "rec", tmp_path / "summary.json"
    args = ["--checkpoint", ckpt, "--robot", robot, "--camera", "sim", "--sim_task", task,
            "--sim_seed", str(scene), "--max_duration", "40", "--record", str(rec), "--summary_json", str(summary),
            "--inference_budget", "0.5", "--max_frame_age", "1.0", "--watchdog_hz", "2"]
    if robot == "ur5":
        args += ["--emulate", "--robot_ip", f"127.0.0.{180 + os.getpid() % 50}"]
    p = _run_robot(*args)
    out = p.stdout + p.stderr
    assert p.returncode == 0, out[-3000:]
    s = json.loads(summary.read_text())
    ep = s["episodes"][0]
    assert ep["task_status"]["stages_completed"] == 3, (ep, out[-2000:])
    assert "success, 3 stage(s) completed" in s["message"], s["message"]
    assert ep["chunks"] >= 3
    if robot == "ur5":  # it went through ur_rtde: the control script was stopped at the end
        assert any(x.startswith("stopScript") for x in s["shutdown"]), s["shutdown"]
    ds = check_recording(rec, min_ticks=10)
    assert ds.read_labels(0).stage.max() == 2  # the recorded predicted stages went through all three


def test_a_seed_ensemble_completes_push_buttons_on_the_sim_robot(solving_checkpoint, tmp_path):
    """`--checkpoint A,B`: one trained checkpoint twice, voted chunk by chunk (medoid), drives the robot as
    that checkpoint does; the members' limits are checked and the log names the ensemble."""
    ckpt, task, scene = solving_checkpoint
    summary = tmp_path / "summary.json"
    p = _run_robot("--checkpoint", f"{ckpt},{ckpt}", "--ensemble_combine", "medoid", "--robot", "sim",
                   "--camera", "sim", "--sim_task", task, "--sim_seed", str(scene), "--max_duration", "40",
                   "--summary_json", str(summary), "--inference_budget", "1.0", "--max_frame_age", "2.0")
    out = p.stdout + p.stderr
    assert p.returncode == 0, out[-3000:]
    assert "a seed ensemble of 2 trainings (medoid)" in out
    ep = json.loads(summary.read_text())["episodes"][0]
    assert ep["task_status"]["stages_completed"] == 3, (ep, out[-2000:])
