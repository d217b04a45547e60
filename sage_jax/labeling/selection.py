"""`label select`: core-set (or random) choice of the episodes a person should label."""

from __future__ import annotations

import time

from sage_jax.data.dataset import Dataset
from sage_jax.labeling import coreset
from sage_jax.labeling.workspace import manual_episodes, write_selection

METHODS = ("active", "random")


def select(dataset: Dataset, budget: int, *, method: str = "active", encoder=None, seed: int = 0,
           frame_stride: int = 1, block_frames: int = 0, count_labeled: bool = True, write: bool = True) -> dict:
    """Choose ``budget`` episodes to label. Episodes already labeled by hand count as selected
    (``count_labeled``) and are not chosen again. Validates everything before computing or writing.

    ``encoder`` is a `LoadedModel` (diffusion-only) or precomputed per-episode features; needed for 'active'.
    """
    if method not in METHODS:
        raise coreset.SelectionError(f"--method={method!r}: expected one of {METHODS}")
    already = manual_episodes(dataset) if count_labeled else []
    free = len(dataset) - len(already)
    if budget < 1 or budget > free:
        raise coreset.SelectionError(
            f"--budget={budget}: expected 1..{free} ({len(dataset)} episodes in {dataset.root}, "
            f"{len(already)} already labeled by hand)")
    info = {"method": method, "budget": int(budget), "seed": int(seed), "already_labeled": len(already)}
    if method == "random":
        chosen = coreset.random_selection(len(dataset), budget, seed=seed, already=already)
    else:
        if encoder is None:
            raise coreset.SelectionError("active selection needs the core-set encoder (--encoder_workdir)")
        t0 = time.perf_counter()
        if isinstance(encoder, list):
            feats = encoder
        else:
            from sage_jax.labeling.features import episode_frame_features
            feats = episode_frame_features(encoder, dataset)
        t1 = time.perf_counter()
        delta = coreset.coverage_matrix(feats, block_frames=block_frames, frame_stride=frame_stride)
        t2 = time.perf_counter()
        chosen = coreset.greedy_core_set(delta, budget, seed=seed, already=already)
        t3 = time.perf_counter()
        info.update(frame_stride=int(frame_stride), psi=coreset.core_set_radius(delta, list(already) + chosen),
                    feature_seconds=t1 - t0, coverage_seconds=t2 - t1, greedy_seconds=t3 - t2)
    if write:
        info["path"] = str(write_selection(dataset, chosen, info))
    info["indices"] = [int(i) for i in chosen]
    info["episodes"] = [dataset.episode_ids[i] for i in chosen]
    return info
