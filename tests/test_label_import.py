"""`label import`, workspaces and `label report`: boundaries <-> labels, bad files change nothing."""

import json
import subprocess
import sys

import numpy as np
import pytest

from sage_jax.data.dataset import Dataset, Labels
from sage_jax.labeling import boundaries as bd
from sage_jax.labeling.report import report
from sage_jax.labeling.workspace import ground_truth_boundaries, read_ground_truth

from label_helpers import tiny_workspace


def test_fork_moves_labels_to_ground_truth_and_shares_frames(tmp_path):
    ws = tiny_workspace(tmp_path)
    src = Dataset.open(tmp_path / "source")
    assert len(ws) == len(src) and all(ws.read_labels(i) is None for i in range(len(ws)))
    np.testing.assert_array_equal(read_ground_truth(ws, 2).stage, src.read_labels(2).stage)
    np.testing.assert_array_equal(ws.load_episode(1).rgb["camera0"], src.load_episode(1).rgb["camera0"])


def test_round_trip_and_import_csv_json(tmp_path):
    stage = np.array([0, 0, 1, 1, 1, 2])
    assert bd.boundaries_from_stages(stage) == [(0, 0), (2, 1), (5, 2)]
    np.testing.assert_array_equal(bd.stages_from_boundaries([(0, 0), (2, 1), (5, 2)], 6, 3), stage)
    ws = tiny_workspace(tmp_path)
    content = ground_truth_boundaries(ws, [0, 1])
    (tmp_path / "b.json").write_text(json.dumps(content))
    assert bd.import_boundaries(ws, tmp_path / "b.json") == [0, 1]
    np.testing.assert_array_equal(ws.read_labels(0).stage, read_ground_truth(ws, 0).stage)
    assert ws.read_labels(0).source == "manual"
    # CSV: episode by index, stages by name, rows in any order
    pairs = ground_truth_boundaries(ws, [2])["episode_000002"][::-1]
    rows = ["episode,frame,stage"] + [f"2,{f},{ws.stage_names[s]}" for f, s in pairs]
    (tmp_path / "b.csv").write_text("\n".join(rows) + "\n")
    assert bd.import_boundaries(ws, tmp_path / "b.csv") == [2]
    np.testing.assert_array_equal(ws.read_labels(2).stage, read_ground_truth(ws, 2).stage)


@pytest.mark.parametrize("content, message", [
    ({"episode_000000": [[0, 0]], "episode_999999": [[0, 0]]}, "episode_999999' is not in"),
    ({"episode_000000": [[0, 0], [10_000, 1]]}, "frame 10000 is out of range"),
    ({"episode_000000": [[0, 0], [5, 3]]}, r"stage id 3 is outside \[0, 3\)"),
    ({"episode_000000": [[0, -1]]}, r"stage id -1 is outside"),
    ({"episode_000000": [[3, 0]]}, "starts at frame 3, expected 0"),
    ({"episode_000000": [[0, 0], [5, 1], [5, 2]]}, "strictly increasing"),
    ({"episode_000000": [[0, "grasp"]]}, "neither an integer id nor one of"),
])
def test_bad_boundary_files_write_nothing(tmp_path, content, message):
    ws = tiny_workspace(tmp_path)
    ws.write_labels(1, Labels.from_stages(np.zeros(ws.lengths[1], np.int32), "manual"))
    before = sorted(p.name for p in (ws.root / "labels").iterdir())
    # a valid episode first: it must not be written either
    content = {"episode_000001": [[0, 2]], **content}
    (tmp_path / "bad.json").write_text(json.dumps(content))
    with pytest.raises(bd.BoundaryError, match=message):
        bd.import_boundaries(ws, tmp_path / "bad.json")
    assert sorted(p.name for p in (ws.root / "labels").iterdir()) == before
    assert (ws.read_labels(1).stage == 0).all()


def test_cli_errors_are_one_line_and_exit_2(tmp_path):
    ws = tiny_workspace(tmp_path)
    (tmp_path / "bad.csv").write_text("episode,frame,stage\nepisode_000000,0,0\nepisode_000000,99999,1\n")
    r = subprocess.run([sys.executable, "-m", "sage_jax.label", "import", f"--dataset={ws.root}",
                        f"--boundaries={tmp_path / 'bad.csv'}"], capture_output=True, text=True)
    assert r.returncode == 2 and "frame 99999 is out of range" in r.stderr, r.stderr
    r = subprocess.run([sys.executable, "-m", "sage_jax.label", "select", f"--dataset={ws.root}", "--budget=7",
                        "--method=random"], capture_output=True, text=True)
    assert r.returncode == 2 and "--budget=7: expected 1..6" in r.stderr, r.stderr
    assert not (ws.root / "labeling" / "to_label.json").exists()
    r = subprocess.run([sys.executable, "-m", "sage_jax.label", "select", f"--dataset={ws.root}", "--budget=2",
                        "--method=random", "--seed=3"], capture_output=True, text=True)
    assert r.returncode == 0 and "episodes to label: episode_" in r.stdout, r.stderr
    assert json.loads((ws.root / "labeling" / "to_label.json").read_text())["budget"] == 2


def test_report_accuracy_mislabeled_and_timelines(tmp_path):
    ws = tiny_workspace(tmp_path)
    for i in range(len(ws)):
        gt = read_ground_truth(ws, i).stage.copy()
        if i == 0:
            gt[: len(gt) // 2] = (gt[: len(gt) // 2] + 1) % 3  # about half wrong
        ws.write_labels(i, Labels.from_stages(gt, "auto" if i else "manual"))
    out = report(ws, tmp_path / "rep")
    assert out["episodes_with_ground_truth"] == 6 and out["mislabeled_episodes"] == 1
    accs = [e["accuracy"] for e in out["per_episode"]]
    assert accs[1:] == [1.0] * 5 and accs[0] < 0.9
    assert out["mean_accuracy"] == pytest.approx(np.mean(accs))
    pngs = sorted((tmp_path / "rep" / "timelines").glob("*.png"))
    assert len(pngs) == 6 and json.loads((tmp_path / "rep" / "report.json").read_text())["mislabeled_episodes"] == 1
