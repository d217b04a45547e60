"""`label apply`: the auto-label model's scanned recurrence over every episode without
manual labels, written as ``source=auto`` labels with per-frame confidence.

Episodes are grouped by length into batches and edge-padded to a length bucket
(`offline_eval.pad_to_bucket`), so a few compiled programs cover any dataset. Online
stage probabilities are kept beside the labels (``labeling/probs/<id>.npz``) so
smoothing can be compared with the online recurrence without rerunning the model.
Manual labels are never overwritten (`Dataset.write_labels`). With ``smoothing_method`` the
labels come from an offline pass over the whole episode (`smoothing`).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from sage_jax.data.dataset import Dataset, Labels
from sage_jax.inference import episode_recurrence
from sage_jax.models.sage import transition_fn
from sage_jax.labeling import smoothing
from sage_jax.labeling.model_io import LoadedModel, check_crop
from sage_jax.training.offline_eval import bucket, pad_to_bucket


@dataclasses.dataclass
class ApplyResult:
    written: list[int]
    skipped_manual: list[int]
    frames: int
    seconds: float  # wall time of the recurrence calls, compilation included
    warm_frames: int  # frames processed by calls whose program was already compiled
    warm_seconds: float

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.seconds if self.seconds else float("nan")

    @property
    def warm_frames_per_s(self) -> float:
        return self.warm_frames / self.warm_seconds if self.warm_seconds else float("nan")

    def to_json(self) -> dict:
        return {"written": len(self.written), "skipped_manual": len(self.skipped_manual), "frames": self.frames,
                "seconds": self.seconds, "frames_per_s": self.frames_per_s,
                "warm_frames_per_s": self.warm_frames_per_s}


def targets(dataset: Dataset) -> list[int]:
    """Episodes `apply` labels by default: all without manual labels."""
    out = []
    for i in range(len(dataset)):
        lab = dataset.read_labels(i)
        if lab is None or lab.source != "manual":
            out.append(i)
    return out


_RECURRENCES: dict = {}


def make_recurrence(loaded: LoadedModel):
    """The jitted (params, images, proprio) -> stage probs program, one per model spec and sampling config."""
    model, cfg = loaded.model, loaded.sampling
    if not model.spec.use_state:
        raise ValueError(f"{loaded.workdir}: this checkpoint has no state network (model.use_state=False); "
                         f"train the auto-label model with python -m sage_jax.label train")
    key = (model.spec, cfg)
    if key not in _RECURRENCES:
        _RECURRENCES[key] = jax.jit(lambda p, i, q: _probs_and_transitions(model, p, i, q, cfg))
    return _RECURRENCES[key]


def _probs_and_transitions(model, params, images, proprio, cfg):
    """Online ŝ [B, T, K] and the network's conditional transitions P(s_t = j | s_{t-1} = i, e_t)
    [B, T, K, K] (for the io_ smoothers; K extra evaluations of the small state network per frame)."""
    probs, _, e = episode_recurrence(model, params, images, proprio, cfg)
    b, t, d = e.shape
    k = model.spec.num_stages
    step = transition_fn(model, params)

    def from_stage(onehot):
        _, logits = step(jnp.broadcast_to(onehot, (b * t, k)), e.reshape(b * t, d))
        return jax.nn.softmax(logits, -1).reshape(b, t, k)

    trans = jax.vmap(from_stage)(jnp.eye(k))  # [K(prev), B, T, K(next)]
    return probs, jnp.moveaxis(trans, 0, 2)


def online_probs(loaded: LoadedModel, dataset: Dataset, episodes: Sequence[int], *, batch_episodes: int = 4,
                 bucket_multiple: int = 64, recurrence=None, timings: dict | None = None):
    """Yield (episode index, stage probs [T, K], transitions [T, K, K]) from the free-running recurrence."""
    run = recurrence or make_recurrence(loaded)
    cams = loaded.spec.cameras
    check_crop(loaded, dataset)
    order = sorted(episodes, key=lambda i: dataset.lengths[i])
    seen_shapes = set()
    timings = {} if timings is None else timings
    for k in ("frames", "seconds", "warm_frames", "warm_seconds"):
        timings.setdefault(k, 0)
    for g in range(0, len(order), batch_episodes):
        group = order[g:g + batch_episodes]
        eps = [dataset.load_episode(int(i)) for i in group]
        tb = bucket(max(e.length for e in eps), bucket_multiple)
        rows = eps + [eps[-1]] * (batch_episodes - len(eps))
        images = {c: np.stack([pad_to_bucket(np.asarray(e.rgb[c]), tb) for e in rows]) for c in cams}
        proprio = np.stack([pad_to_bucket(loaded.transform.proprio_in(e.proprio), tb) for e in rows])
        t0 = time.perf_counter()
        probs, trans = run(loaded.params, {c: jnp.asarray(v) for c, v in images.items()}, jnp.asarray(proprio))
        probs, trans = np.asarray(probs), np.asarray(trans)
        dt = time.perf_counter() - t0
        n = sum(e.length for e in eps)
        timings["frames"] += n
        timings["seconds"] += dt
        if tb in seen_shapes:
            timings["warm_frames"] += n
            timings["warm_seconds"] += dt
        seen_shapes.add(tb)
        for i, e, p, tr in zip(group, eps, probs, trans):
            yield int(i), p[: e.length], tr[: e.length]


def save_probs(dataset: Dataset, i: int, probs: np.ndarray, transitions: np.ndarray) -> None:
    d = Path(dataset.root) / "labeling" / "probs"
    d.mkdir(parents=True, exist_ok=True)
    np.savez(d / f"{dataset.episode_ids[i]}.npz", probs=probs.astype(np.float32),
             transitions=transitions.astype(np.float32))


def load_probs(dataset: Dataset, i: int, key: str = "probs") -> np.ndarray | None:
    """What `apply` kept for episode i: ``probs`` [T, K] or ``transitions`` [T, K, K]."""
    path = Path(dataset.root) / "labeling" / "probs" / f"{dataset.episode_ids[i]}.npz"
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as z:
        return z[key] if key in z.files else None


def apply_labels(loaded: LoadedModel, dataset: Dataset, episodes: Sequence[int] | None = None, *,
                 smoothing_method: str = "none", stage_prior: str = "left_to_right", switch_prob: float = 0.05,
                 batch_episodes: int = 4, keep_probs: bool = True) -> ApplyResult:
    """Label ``episodes`` (default `targets`) with ``source=auto``; manual labels are skipped."""
    if smoothing_method not in smoothing.METHODS:
        raise ValueError(f"--smoothing={smoothing_method!r}: expected one of {smoothing.METHODS}")
    if loaded.spec.num_stages != dataset.num_stages:
        raise ValueError(f"the model knows {loaded.spec.num_stages} stages, {dataset.root} has {dataset.num_stages}")
    episodes = targets(dataset) if episodes is None else [dataset.index_of(i) for i in episodes]
    timings: dict = {}
    written, skipped = [], []
    for i, probs, trans in online_probs(loaded, dataset, episodes, batch_episodes=batch_episodes, timings=timings):
        stage, conf = smoothing.smooth(probs, smoothing_method, stage_prior, switch_prob,
                                       loaded.sampling.initial_stage, trans)
        if dataset.write_labels(i, Labels(stage.astype(np.int32), "auto", conf.astype(np.float32))):
            written.append(i)
            if keep_probs:
                save_probs(dataset, i, probs, trans)
        else:
            skipped.append(i)
    return ApplyResult(sorted(written), sorted(skipped), int(timings.get("frames", 0)),
                       float(timings.get("seconds", 0.0)), int(timings.get("warm_frames", 0)),
                       float(timings.get("warm_seconds", 0.0)))
