"""The two models the labeling pipeline trains, both ordinary `train_and_evaluate` runs:

* the core-set feature encoder: SAGE with ``model.use_state=False`` (diffusion loss only,
  no stage), trained on every episode;
* the auto-label model: SAGE with ``model.use_diffusion=False`` (the state transition
  network and its vision encoder alone), trained on the manually labeled subset with
  soft labels (δ = ``data.soft_label_delta_s``) and the KL loss.

Their configs live in ``configs/autolabel.py`` (``:encoder`` for the former, ``:tiny``
to shrink either); this module only pins the fields the roles require.
"""

from __future__ import annotations

import json
from pathlib import Path

from sage_jax.data.dataset import Dataset
from sage_jax.labeling.model_io import load_model
from sage_jax.training.checkpoint import Checkpointer, find_checkpoint_dir


class LabelingError(ValueError):
    """A labeling step cannot run (missing labels, checkpoint, ...); nothing is written."""


def _unlocked_copy(config):
    c = config.copy_and_resolve_references()
    try:
        c.unlock()
    except AttributeError:
        pass
    return c


def encoder_config(config, dataset_path) -> object:
    """The core-set encoder role: diffusion loss only, every episode, no held-out split."""
    c = _unlocked_copy(config)
    c.dataset = str(dataset_path)
    c.model.use_state = False
    c.model.use_diffusion = True
    c.data.episodes = "all"
    c.data.val_fraction = 0.0
    c.train.eval_episodes = 0
    return c


def autolabel_config(config, dataset_path, label_sources: str = "manual") -> object:
    """The auto-label role: state network alone, trained only on fully labeled ``label_sources`` episodes."""
    c = _unlocked_copy(config)
    c.dataset = str(dataset_path)
    c.model.use_state = True
    c.model.use_diffusion = False
    c.data.episodes = "labeled"
    c.data.label_sources = label_sources
    c.data.val_fraction = 0.0
    c.train.eval_episodes = 0
    return c


def has_checkpoint(workdir) -> bool:
    d = Path(workdir) / "checkpoints"
    if not d.is_dir():
        return False
    ckpt = Checkpointer(find_checkpoint_dir(workdir), read_only=True)
    try:
        return ckpt.latest_step() is not None
    finally:
        ckpt.close()


def finished(workdir, config) -> bool:
    if not has_checkpoint(workdir):
        return False
    ckpt = Checkpointer(find_checkpoint_dir(workdir), read_only=True)
    try:
        return int(ckpt.latest_step()) >= int(config.train.steps)
    finally:
        ckpt.close()


def _train(config, workdir) -> dict:
    from sage_jax.training.loop import train_and_evaluate
    return train_and_evaluate(config, workdir)


def train_encoder(dataset_path, workdir, config) -> dict:
    """Train (or resume, or reuse if finished) the core-set feature encoder."""
    c = encoder_config(config, dataset_path)
    if finished(workdir, c):
        return {"workdir": str(workdir), "finished": True, "reused": True}
    return _train(c, workdir)


def train_autolabel(dataset_path, workdir, config, label_sources: str = "manual", *, check: bool = True) -> dict:
    """Train (or resume) the auto-label model on the labeled subset; then, with ``check``, run its
    self-check over those episodes (`sage_jax.labeling.self_check`: WORKDIR/self_check.json, and a
    warning when the model does not reproduce them)."""
    ds = Dataset.open(dataset_path)
    sources = {s.strip() for s in label_sources.split(",") if s.strip()}
    labeled = []
    for i in range(len(ds)):
        lab = ds.read_labels(i)
        if lab is not None and lab.source in sources and bool((lab.stage >= 0).all()):
            labeled.append(ds.episode_ids[i])
    n = len(labeled)
    if n == 0:
        raise LabelingError(f"{ds.root}: no episode is fully labeled with source in {sorted(sources)}; label some "
                            f"first (python -m sage_jax.label select / serve / import)")
    # A workdir belongs to one labeled set: resuming it after more labeling would silently ignore them.
    record = Path(workdir) / "labeled_episodes.json"
    if record.exists() and json.loads(record.read_text()) != labeled:
        raise LabelingError(f"{workdir} was trained on a different set of labeled episodes than {ds.root} has now; "
                            f"use a new --workdir to train on the current labels")
    record.parent.mkdir(parents=True, exist_ok=True)
    record.write_text(json.dumps(labeled) + "\n")
    c = autolabel_config(config, dataset_path, label_sources)
    if finished(workdir, c):
        result = {"workdir": str(workdir), "finished": True, "reused": True, "labeled_episodes": n}
    else:
        result = _train(c, workdir)
        result["labeled_episodes"] = n
    if check and result.get("finished"):
        from sage_jax.labeling.self_check import recorded_summary
        result["self_check"] = recorded_summary(workdir, dataset_path, labeled)
    return result


__all__ = ["LabelingError", "encoder_config", "autolabel_config", "train_encoder", "train_autolabel",
           "has_checkpoint", "finished", "load_model"]
