"""Dataset layer: format, lazy loading, labels apart from frames, and clear errors on bad data."""

import json

import numpy as np
import pytest

from sage_jax.data.dataset import Dataset, DatasetError, Labels


def make(tmp_path, **kw):
    return Dataset.create(tmp_path / "ds", task="t", fps=10, stage_names=["a", "b"], cameras={"camera0": (8, 8)}, **kw)


def episode(T=5, P=7, A=7):
    rng = np.random.default_rng(T)
    return dict(rgb={"camera0": rng.integers(0, 255, (T, 8, 8, 3), dtype=np.uint8)},
                proprio=rng.normal(size=(T, P)).astype(np.float32), action=rng.normal(size=(T, A)).astype(np.float32))


def test_append_reload_lazy_and_manifest(tmp_path):
    ds = make(tmp_path)
    e = episode()
    ds.append_episode(**e, labels=Labels.from_stages([0, 0, 1, 1, 1], "sim"), info={"seed": 3})
    ds.append_episode(**episode(7))
    again = Dataset.open(tmp_path / "ds")
    assert again.episode_ids == ["episode_000000", "episode_000001"] and again.lengths == [5, 7]
    ep = again.load_episode(0)
    assert isinstance(ep.rgb["camera0"], np.memmap)
    np.testing.assert_array_equal(ep.rgb["camera0"], e["rgb"]["camera0"])
    assert ep.info == {"seed": 3}
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert manifest["stage_names"] == ["a", "b"] and manifest["episodes"][1]["length"] == 7
    assert again.read_labels(0).source == "sim" and again.read_labels(1) is None
    np.testing.assert_array_equal(again.labeled_mask(), [True, False])
    again.validate()


def test_manual_labels_are_never_overwritten_by_auto(tmp_path):
    ds = make(tmp_path)
    ds.append_episode(**episode())
    assert ds.write_labels(0, Labels.from_stages([0, 0, 0, 1, 1], "manual"))
    assert not ds.write_labels(0, Labels.from_stages([1, 1, 1, 1, 1], "auto"))
    np.testing.assert_array_equal(ds.read_labels(0).stage, [0, 0, 0, 1, 1])
    assert ds.write_labels(0, Labels.from_stages([1, 1, 1, 1, 1], "manual"))


@pytest.mark.parametrize("mutate,match", [
    (lambda e: e["rgb"].pop("camera0"), "rgb/camera0"),
    (lambda e: e.update(proprio=e["proprio"][:, :3]), "'proprio' has shape"),
    (lambda e: e.update(proprio=e["proprio"][:4]), "'proprio' has 4 frames"),
    (lambda e: e["action"].__setitem__((2, 1), np.nan), "'action' holds NaN or Inf \\(first at frame 2\\)"),
    (lambda e: e["rgb"].update(camera0=e["rgb"]["camera0"].astype(np.float32)), "'rgb/camera0' has dtype float32"),
    (lambda e: e.update(action=np.zeros((0, 7), np.float32)), "empty"),
])
def test_bad_episodes_name_episode_and_key(tmp_path, mutate, match):
    ds = make(tmp_path)
    e = episode()
    mutate(e)
    with pytest.raises(DatasetError, match=match) as info:
        ds.append_episode(**e)
    assert "episode_000000" in str(info.value)
    assert len(Dataset.open(tmp_path / "ds")) == 0  # nothing was listed


def test_bad_labels_rejected_and_nothing_written(tmp_path):
    ds = make(tmp_path)
    ds.append_episode(**episode())
    with pytest.raises(DatasetError, match="holds 2 at frame 4.*\\[0, 2\\)"):
        ds.write_labels(0, Labels.from_stages([0, 0, 1, 1, 2], "manual"))
    with pytest.raises(DatasetError, match="shape \\(4,\\), expected \\(5,\\)"):
        ds.write_labels(0, Labels.from_stages([0, 0, 1, 1], "manual"))
    with pytest.raises(DatasetError, match="source"):
        ds.write_labels(0, Labels.from_stages([0] * 5, "guess"))
    assert ds.read_labels(0) is None


def test_corrupt_files_are_reported(tmp_path):
    ds = make(tmp_path)
    ds.append_episode(**episode())
    (tmp_path / "ds" / "episodes" / "episode_000000" / "proprio.npy").unlink()
    with pytest.raises(DatasetError, match="missing key 'proprio'"):
        Dataset.open(tmp_path / "ds").load_episode(0)
    np.save(tmp_path / "ds" / "episodes" / "episode_000000" / "proprio.npy", np.zeros((5, 7), np.float64))
    with pytest.raises(DatasetError, match="'proprio' is float64"):
        Dataset.open(tmp_path / "ds").load_episode(0)
    (tmp_path / "ds" / "manifest.json").write_text("{")
    with pytest.raises(DatasetError, match="manifest.json: not valid JSON"):
        Dataset.open(tmp_path / "ds")


def test_refuses_to_overwrite_and_opens_existing(tmp_path):
    make(tmp_path)
    with pytest.raises(DatasetError, match="already exists"):
        make(tmp_path)
    assert len(make(tmp_path, exist_ok=True)) == 0
    with pytest.raises(DatasetError, match="no manifest.json"):
        Dataset.open(tmp_path / "nothing")


def test_action_weight_round_trips_defaults_to_ones_and_bad_weights_are_refused(tmp_path):
    ds = make(tmp_path)
    w = np.array([1, 0, 0, 1, 1], np.float32)
    ds.append_episode(**episode(), action_weight=w)
    ds.append_episode(**episode(4))
    again = Dataset.open(tmp_path / "ds")
    np.testing.assert_array_equal(again.load_episode(0).action_weights(), w)
    assert again.load_episode(1).action_weight is None
    np.testing.assert_array_equal(again.load_episode(1).action_weights(), np.ones(4))
    again.validate()
    with pytest.raises(DatasetError, match="episode_000002.*'action_weight' holds 2.0 at frame 1"):
        ds.append_episode(**episode(), action_weight=np.array([1, 2, 1, 1, 1], np.float32))
    with pytest.raises(DatasetError, match="'action_weight' has 3 frames, expected 5"):
        ds.append_episode(**episode(), action_weight=np.ones(3))
    assert Dataset.open(tmp_path / "ds").lengths == [5, 4]  # nothing half-written
    np.save(tmp_path / "ds" / "episodes" / "episode_000001" / "action_weight.npy", np.ones(2, np.float32))
    with pytest.raises(DatasetError, match="episode_000001.*'action_weight' is float32\\[2\\], expected float32\\[4\\]"):
        Dataset.open(tmp_path / "ds").load_episode(1)
