"""The labeling pipeline end to end on a tiny synthetic workspace: select -> import -> train -> apply -> report."""

import json

import numpy as np
import pytest

from sage_jax.labeling import autolabel
from sage_jax.labeling.apply import apply_labels, load_probs
from sage_jax.labeling.boundaries import import_boundaries
from sage_jax.labeling.model_io import init_from_config, load_model
from sage_jax.labeling.report import report, smoothing_comparison
from sage_jax.labeling.selection import select
from sage_jax.labeling.workspace import ground_truth_boundaries, read_ground_truth

from configs_loader import load_config
from label_helpers import tiny_workspace


def _config(encoder=False):
    c = load_config("autolabel.py", "tiny,steps=3" + (",encoder" if encoder else ""))
    c.train.batch_size = 8
    return c


def test_configs():
    c, e = _config(), _config(encoder=True)
    assert not c.model.use_diffusion and c.model.use_state and c.data.episodes == "labeled"
    assert c.data.label_sources == "manual" and c.data.val_fraction == 0 and c.data.soft_label_delta_s == 1.0
    assert not e.model.use_state and e.model.use_diffusion
    # The auto-label model trains free-running (scheduled sampling ramped to 1) on windows longer than a
    # soft-label ramp at 10 fps (2δ + 1 frames): it must learn to finish a boundary from its own estimate.
    for arg in ("", "small"):
        a = load_config("autolabel.py", arg)
        assert a.train.state_input == "scheduled_sampling" and a.train.scheduled_sampling_max == 1.0
        assert a.data.window > 2 * a.data.soft_label_delta_s * 10 + 1
    assert load_config("autolabel.py", "small,crop=56").data.crop == 56
    assert load_config("autolabel.py", "small,crop=56,encoder").data.crop == 56


def test_select_import_train_apply_report(tmp_path):
    ws = tiny_workspace(tmp_path, episodes=6, image_size=32)
    with pytest.raises(autolabel.LabelingError, match="no episode is fully labeled"):
        autolabel.train_autolabel(ws.root, tmp_path / "never", _config())
    encoder = init_from_config(_config(encoder=True), ws)
    info = select(ws, 2, method="active", encoder=encoder, seed=0, frame_stride=1)
    assert info == {**info, "indices": select(ws, 2, method="active", encoder=encoder, seed=0, frame_stride=1,
                                              write=False)["indices"]}  # deterministic
    chosen = info["indices"]
    assert json.loads((ws.root / "labeling" / "to_label.json").read_text())["indices"] == chosen
    (tmp_path / "b.json").write_text(json.dumps(ground_truth_boundaries(ws, chosen)))
    assert import_boundaries(ws, tmp_path / "b.json") == sorted(chosen)
    # an episode labeled by hand counts as selected next time
    assert not set(select(ws, 2, method="active", encoder=encoder, write=False)["indices"]) & set(chosen)

    result = autolabel.train_autolabel(ws.root, tmp_path / "autolabel", _config())
    assert result["labeled_episodes"] == 2 and result["finished"]
    # the self-check ran the free recurrence over the 2 labeled episodes and recorded it
    sc = json.loads((tmp_path / "autolabel" / "self_check.json").read_text())
    assert sc["episodes"] == 2 and set(sc["per_episode"]) == {ws.episode_ids[i] for i in chosen}
    assert result["self_check"]["passed"] == (sc["min_accuracy"] >= 0.9) == (not sc["below_threshold"])
    assert autolabel.train_autolabel(ws.root, tmp_path / "autolabel", _config())["reused"]  # finished: reused
    loaded = load_model(tmp_path / "autolabel")
    assert loaded.spec.use_state and not loaded.spec.use_diffusion
    manual_before = {i: ws.read_labels(i).stage.copy() for i in chosen}

    res = apply_labels(loaded, ws, batch_episodes=3)
    others = [i for i in range(len(ws)) if i not in chosen]
    assert res.written == others and res.skipped_manual == [] and res.frames == sum(ws.lengths[i] for i in others)
    for i in others:
        lab = ws.read_labels(i)
        assert lab.source == "auto" and lab.stage.shape == (ws.lengths[i],)
        assert ((lab.stage >= 0) & (lab.stage < 3)).all()
        assert (0 <= lab.confidence).all() and (lab.confidence <= 1).all()
        assert load_probs(ws, i).shape == (ws.lengths[i], 3)
    # manual labels are never overwritten, even when asked for explicitly
    res = apply_labels(loaded, ws, episodes=chosen + others[:1], smoothing_method="viterbi",
                       batch_episodes=3)
    assert res.skipped_manual == sorted(chosen) and res.written == others[:1]
    assert (np.diff(ws.read_labels(others[0]).stage) >= 0).all()  # left-to-right prior: stages only advance
    for i in chosen:
        np.testing.assert_array_equal(ws.read_labels(i).stage, manual_before[i])
        assert ws.read_labels(i).source == "manual"

    # more labels later: the old workdir is refused rather than silently reused
    (tmp_path / "more.json").write_text(json.dumps(ground_truth_boundaries(ws, others[2:3])))
    import_boundaries(ws, tmp_path / "more.json")
    with pytest.raises(autolabel.LabelingError, match="different set of labeled episodes"):
        autolabel.train_autolabel(ws.root, tmp_path / "autolabel", _config())

    rep = report(ws, tmp_path / "report")
    assert rep["manual_episodes"] == 3 and rep["episodes_with_ground_truth"] == 6
    manual_accs = [e["accuracy"] for e in rep["per_episode"] if e["source"] == "manual"]
    assert manual_accs == [1.0, 1.0, 1.0]
    comp = smoothing_comparison(ws, others)
    assert set(comp) >= {"online", "forward_backward/left_to_right", "viterbi/left_to_right"}
    assert comp["online"]["episodes"] == len(others)
    gt = read_ground_truth(ws, others[1]).stage
    assert comp["online"]["mean_accuracy"] is not None and len(gt) == ws.lengths[others[1]]


def test_apply_refuses_a_crop_larger_than_the_frames(tmp_path):
    loaded = init_from_config(_config(), tiny_workspace(tmp_path / "big", episodes=2, image_size=32))  # crops 28 px
    ws = tiny_workspace(tmp_path / "small", episodes=2, image_size=16)
    with pytest.raises(ValueError, match="crops 28 px"):
        apply_labels(loaded, ws)
    assert all(ws.read_labels(i) is None or ws.read_labels(i).source != "auto" for i in range(len(ws)))


def test_self_check_flags_episodes_the_model_does_not_reproduce(tmp_path):
    """The check compares the model's free-running estimate with the episodes' labels: labels the
    estimate agrees with pass; the same episode relabeled against it fails, and a warning says what to do."""
    from sage_jax.labeling.boundaries import write_manual
    from sage_jax.labeling.self_check import check_and_record, self_check
    ws = tiny_workspace(tmp_path, episodes=3, image_size=32)
    loaded = init_from_config(_config(), ws)
    from sage_jax.labeling.apply import online_probs
    agree = {i: probs.argmax(-1).astype(np.int32) for i, probs, _ in online_probs(loaded, ws, [0, 1])}
    write_manual(ws, agree)
    ids = [ws.episode_ids[0], ws.episode_ids[1]]
    good = self_check(loaded, ws, ids)
    assert good["passed"] and good["min_accuracy"] == 1.0
    write_manual(ws, {1: (agree[1] + 1) % 3})  # every frame now disagrees with the model
    bad = self_check(loaded, ws, ids)
    assert not bad["passed"] and bad["below_threshold"] == [ws.episode_ids[1]]
    assert bad["per_episode"][ws.episode_ids[1]] == 0.0 and bad["per_episode"][ws.episode_ids[0]] == 1.0
    workdir = tmp_path / "model"
    workdir.mkdir()
    warnings = []
    from unittest import mock
    with mock.patch("sage_jax.labeling.model_io.load_model", return_value=loaded):
        rec = check_and_record(workdir, ws.root, ids, log=warnings.append)
    assert not rec["passed"] and json.loads((workdir / "self_check.json").read_text())["below_threshold"] == [
        ws.episode_ids[1]]
    assert len(warnings) == 1 and "--config.seed" in warnings[0] and "1 of 2" in warnings[0]
