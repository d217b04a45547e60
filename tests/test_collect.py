"""sage_jax.collect: a valid dataset with sim labels, resumable, refuses a different task."""

import json
import subprocess
import sys

import numpy as np
import pytest

from sage_jax.data.dataset import Dataset
from sage_jax.sim.collect_lib import collect, episode_seed


def test_collect_writes_valid_dataset_and_resumes(tmp_path):
    out = tmp_path / "ds"
    s = collect("push_buttons", 2, out, workers=1, image_size=48, log=lambda m: None)
    assert s["written"] == 2 and s["frames_per_s"] > 0
    ds = Dataset.open(out)
    ds.validate()
    assert ds.task == "push_buttons" and ds.cameras == {"camera0": (48, 48, 3)} and len(ds) == 2
    assert ds.stage_names == ["press_yellow", "press_pink", "press_blue"]
    labels = ds.read_labels(0)
    assert labels.source == "sim" and labels.stage[0] == 0 and labels.stage[-1] == 2
    ep = ds.load_episode(1)
    assert ep.info["seed"] == episode_seed(0, 1) and ep.info["success"] and ep.info["variant"] is None
    first = np.array(ep.rgb["camera0"])

    # resume with 2 worker processes: continues to 3 episodes, keeps the first two
    messages = []
    s = collect("push_buttons", 3, out, workers=2, image_size=48, log=messages.append)
    assert s["written"] == 1 and any("ETA" in m for m in messages)
    ds = Dataset.open(out)
    ds.validate()
    assert len(ds) == 3 and ds.load_episode(2).info["index"] == 2
    assert np.array_equal(np.array(ds.load_episode(1).rgb["camera0"]), first)
    assert collect("push_buttons", 3, out, workers=1, image_size=48, log=lambda m: None)["written"] == 0


def test_collect_is_deterministic_per_episode_index(tmp_path):
    a = collect("wipe_dish", 1, tmp_path / "a", workers=1, image_size=32, seed=7, log=lambda m: None)
    b = collect("wipe_dish", 1, tmp_path / "b", workers=1, image_size=32, seed=7, log=lambda m: None)
    assert a["frames"] == b["frames"]
    ea, eb = Dataset.open(tmp_path / "a").load_episode(0), Dataset.open(tmp_path / "b").load_episode(0)
    assert np.array_equal(ea.action, eb.action) and np.array_equal(ea.rgb["camera0"], eb.rgb["camera0"])


def test_collect_refuses_other_task_or_settings(tmp_path):
    out = tmp_path / "ds"
    collect("push_buttons", 1, out, workers=1, image_size=32, log=lambda m: None)
    with pytest.raises(ValueError, match="push_buttons.*sort_blocks"):
        collect("sort_blocks", 2, out, workers=1, image_size=32, log=lambda m: None)
    with pytest.raises(ValueError, match="image_size"):
        collect("push_buttons", 2, out, workers=1, image_size=48, log=lambda m: None)
    with pytest.raises(ValueError, match="perturb=0.0, not 0.03.*--perturb"):  # clean data stays clean
        collect("push_buttons", 2, out, workers=1, image_size=32, perturb=0.03, log=lambda m: None)
    with pytest.raises(ValueError, match="perturb=-0.01.*>= 0 metres"):
        collect("push_buttons", 2, tmp_path / "neg", workers=1, image_size=32, perturb=-0.01, log=lambda m: None)
    with pytest.raises(ValueError, match="near_miss=0.0, not 0.3.*--near_miss"):
        collect("push_buttons", 2, out, workers=1, image_size=32, near_miss=0.3, log=lambda m: None)
    with pytest.raises(ValueError, match="near_miss=1.5.*probability"):
        collect("push_buttons", 2, tmp_path / "nm", workers=1, image_size=32, near_miss=1.5, log=lambda m: None)
    with pytest.raises(ValueError, match="valid"):
        collect("push_buttons:endless", 2, tmp_path / "x", workers=1, log=lambda m: None)
    # a dataset made before --perturb existed records none, and was collected without
    manifest = json.loads((out / "manifest.json").read_text())
    del manifest["metadata"]["perturb"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="perturb=None, not 0.03"):
        collect("push_buttons", 2, out, workers=1, image_size=32, perturb=0.03, log=lambda m: None)
    # a dataset of an older version of the task (here: one that records no version) is not appended to
    assert manifest["metadata"]["task_version"] == 2
    del manifest["metadata"]["task_version"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="version 1 of task 'push_buttons'.*version 2"):
        collect("push_buttons", 2, out, workers=1, image_size=32, log=lambda m: None)
    assert len(Dataset.open(out)) == 1


def test_collect_cli_sort_blocks_pre_grasp(tmp_path):
    out = tmp_path / "sort"
    r = subprocess.run([sys.executable, "-m", "sage_jax.collect", "--task", "sort_blocks", "--episodes", "1",
                        "--out", str(out), "--workers", "1", "--image_size", "32", "--boundary", "pre_grasp"],
                       capture_output=True, text=True, check=True)
    assert json.loads(r.stdout.strip().splitlines()[-1])["written"] == 1
    ds = Dataset.open(out)
    assert ds.manifest["metadata"]["boundary"] == "pre_grasp"
    assert sorted(set(ds.read_labels(0).stage.tolist())) == [0, 1, 2, 3]
    r = subprocess.run([sys.executable, "-m", "sage_jax.collect", "--task", "push_buttons", "--episodes", "2",
                        "--out", str(out), "--workers", "1"], capture_output=True, text=True)
    assert r.returncode == 2 and "sort_blocks" in r.stderr


def test_collect_cli_perturb_and_near_miss_are_recorded_and_kept_on_resume(tmp_path):
    out = tmp_path / "shaken"
    cmd = [sys.executable, "-m", "sage_jax.collect", "--task", "push_buttons", "--out", str(out), "--workers", "1",
           "--image_size", "32", "--near_miss", "0.5", "--perturb", "0.03"]
    subprocess.run(cmd + ["--episodes", "1"], capture_output=True, text=True, check=True)
    ds = Dataset.open(out)
    assert ds.manifest["metadata"]["perturb"] == 0.03 and ds.manifest["metadata"]["near_miss"] == 0.5
    info = ds.load_episode(0).info
    assert info["perturb"] == 0.03 and info["disturbed_frames"] > 0 and info["success"]
    assert info["near_miss"] == 0.5 and info["near_misses"] >= 1
    r = subprocess.run(cmd + ["--episodes", "2"], capture_output=True, text=True, check=True)
    assert json.loads(r.stdout.strip().splitlines()[-1])["written"] == 1
    r = subprocess.run(cmd[:-1] + ["0", "--episodes", "3"], capture_output=True, text=True)
    assert r.returncode == 2 and "perturb=0.03, not 0.0" in r.stderr and len(Dataset.open(out)) == 2
