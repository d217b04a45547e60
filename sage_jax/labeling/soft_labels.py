"""Soft stage labels (SAGE): linear interpolation across each stage boundary.

At a boundary t* (s_{t*-1} != s_{t*}) and for t* − δ <= t <= t* + δ:
    q_t = (δ − t + t*) / (2δ) · s_{t*−1} + (t − t* + δ) / (2δ) · s_{t*}
elsewhere q_t = s_t (one-hot). δ = 0 gives hard labels.
"""

from __future__ import annotations

import numpy as np


def delta_frames(delta_seconds: float, fps: float) -> int:
    """δ in frames from a value in seconds (configs give δ in seconds)."""
    if delta_seconds < 0:
        raise ValueError(f"soft label delta must be >= 0 seconds, got {delta_seconds}")
    return int(round(delta_seconds * fps))


def soft_labels(stages, num_stages: int, delta: int) -> np.ndarray:
    """stages int [T] in [0, K) -> q float32 [T, K]. Windows of adjacent boundaries are applied in order."""
    stages = np.asarray(stages)
    if stages.ndim != 1:
        raise ValueError(f"stages must be 1-D, got shape {stages.shape}")
    if stages.size and (stages.min() < 0 or stages.max() >= num_stages):
        raise ValueError(f"stage ids must lie in [0, {num_stages}); got [{stages.min()}, {stages.max()}]")
    T = stages.shape[0]
    q = np.eye(num_stages, dtype=np.float32)[stages]
    if delta <= 0:
        return q
    boundaries = np.flatnonzero(stages[1:] != stages[:-1]) + 1
    for tb in boundaries:
        before, after = np.eye(num_stages, dtype=np.float32)[[stages[tb - 1], stages[tb]]]
        for t in range(max(0, tb - delta), min(T, tb + delta + 1)):
            w_after = (t - tb + delta) / (2.0 * delta)
            q[t] = (1.0 - w_after) * before + w_after * after
    return q
