"""Relabeling workspaces, ground truth kept aside, and the list of episodes to label.

`fork` makes a workspace from a dataset: a new directory with its own manifest and
``labels/``, whose ``episodes`` is a symlink to the source's frames (nothing is
copied), and whose ``ground_truth/`` holds the source's labels (e.g. the simulator's
``sim`` stages). `label report` scores against ``ground_truth/``; every other step
sees a dataset without labels, as a person with new demonstrations would.

Scoring labels in place instead: copy ``labels/*.npz`` to ``<dataset>/ground_truth/``
before relabeling (``mkdir D/ground_truth && cp D/labels/*.npz D/ground_truth/``); `apply`
replaces every non-manual label (sim labels included), manual ones are kept.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Sequence

import numpy as np

from sage_jax.data.dataset import Dataset, Labels, DatasetError

GROUND_TRUTH = "ground_truth"
SELECTION = Path("labeling") / "to_label.json"


def fork(source, out, *, exist_ok: bool = False) -> Dataset:
    """Create a relabeling workspace at ``out`` sharing ``source``'s frames; its labels move to ground_truth/."""
    src = Dataset.open(source)
    out = Path(out)
    if (out / "manifest.json").exists():
        if exist_ok:
            return Dataset.open(out)
        raise DatasetError(f"{out}: a dataset already exists here; refusing to overwrite it")
    out.mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(exist_ok=True)
    gt = out / GROUND_TRUTH
    gt.mkdir(exist_ok=True)
    for f in (Path(src.root) / "labels").glob("*.npz"):
        shutil.copy2(f, gt / f.name)
    link = out / "episodes"
    if not link.exists():
        os.symlink(Path(src.root).absolute() / "episodes", link, target_is_directory=True)
    manifest = dict(src.manifest)
    manifest["metadata"] = {**manifest.get("metadata", {}), "workspace_of": str(Path(src.root).absolute())}
    tmp = out / ".manifest.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=1) + "\n")
    os.replace(tmp, out / "manifest.json")  # last: a crash leaves no half-made dataset
    return Dataset.open(out)


def read_ground_truth(dataset: Dataset, episode: int, ground_truth=None) -> Labels | None:
    """Ground-truth labels of one episode from ``ground_truth`` (a directory of npz files or a dataset;
    default ``<dataset>/ground_truth``)."""
    eid = dataset.episode_ids[episode]
    root = Path(ground_truth) if ground_truth else Path(dataset.root) / GROUND_TRUTH
    for path in (root / f"{eid}.npz", root / "labels" / f"{eid}.npz"):
        if path.exists():
            with np.load(path, allow_pickle=False) as z:
                stage = z["stage"].astype(np.int32)
                labels = Labels(stage, str(z["source"]), z["confidence"].astype(np.float32))
            if stage.shape != (dataset.lengths[episode],):
                raise DatasetError(f"{path}: ground truth has {stage.shape[0]} frames, episode {eid} has "
                                   f"{dataset.lengths[episode]}")
            return labels
    return None


def write_selection(dataset: Dataset, indices: Sequence[int], info: dict) -> Path:
    path = Path(dataset.root) / SELECTION
    path.parent.mkdir(parents=True, exist_ok=True)
    obj = {**info, "indices": [int(i) for i in indices], "episodes": [dataset.episode_ids[i] for i in indices]}
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(obj, indent=1) + "\n")
    os.replace(tmp, path)
    return path


def read_selection(dataset: Dataset) -> list[int]:
    path = Path(dataset.root) / SELECTION
    if not path.exists():
        return []
    ids = dataset.episode_ids
    return [ids.index(e) for e in json.loads(path.read_text()).get("episodes", []) if e in ids]


def manual_episodes(dataset: Dataset) -> list[int]:
    out = []
    for i in range(len(dataset)):
        lab = dataset.read_labels(i)
        if lab is not None and lab.source == "manual" and bool((lab.stage >= 0).all()):
            out.append(i)
    return out


def ground_truth_boundaries(dataset: Dataset, indices: Sequence[int], ground_truth=None, *,
                            noise_frames: float = 0.0, seed: int = 0) -> dict:
    """A boundary file's content {episode id: [[frame, stage], ...]} from ground truth: the 'oracle
    annotator' of experiments. With ``noise_frames`` = 0 it marks every boundary exactly; above 0 it
    plays a person who marks each one off by a Gaussian number of frames (that standard deviation),
    the boundaries kept in order (see `jitter_boundaries`). Deterministic for a seed, and per episode:
    an episode gets the same marks whichever other episodes are selected with it."""
    from sage_jax.labeling.boundaries import boundaries_from_stages, jitter_boundaries
    if noise_frames < 0:
        raise ValueError(f"annotator noise: {noise_frames} frames, expected >= 0")
    out = {}
    for i in indices:
        gt = read_ground_truth(dataset, int(i), ground_truth)
        if gt is None:
            raise DatasetError(f"{dataset.root}: episode {dataset.episode_ids[i]} has no ground truth")
        b = boundaries_from_stages(gt.stage)
        if noise_frames > 0:
            b = jitter_boundaries(b, len(gt.stage), noise_frames, np.random.default_rng([seed, int(i)]))
        out[dataset.episode_ids[i]] = [list(p) for p in b]
    return out
