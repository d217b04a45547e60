"""Core-set active learning (SAGE, DESIGN §4): which episodes should a person label?

Frame features e_t come from a vision encoder trained with the diffusion loss only (no
stage; `features.py`). With the cosine distance d,

    episode coverage   Δ(O_m, O_n) = max_t min_τ d(e_t^m, e_τ^n)        (how badly n covers m)
    core-set radius    ψ(C)        = max_{m ∉ C} min_{n ∈ C} Δ(O_m, O_n)

and b episodes are chosen greedily, each step adding the episode that makes ψ smallest.

`coverage_matrix` is one jitted program that walks over blocks of episodes with
``lax.map``, so memory is O(block · T² · N) whatever the dataset size, and never
the full [N·T, N·T] frame-distance matrix.
"""

from __future__ import annotations

import functools
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np


class SelectionError(ValueError):
    """Impossible selection request (budget, episode set); nothing is written."""


def pack_features(features: Sequence[np.ndarray], frame_stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Per-episode [T_i, F] features -> padded unit vectors [N, T, F] and a frame mask [N, T]."""
    if not features:
        raise SelectionError("no episodes to select from")
    feats = [np.asarray(f, np.float32)[::max(1, frame_stride)] for f in features]
    dim = feats[0].shape[1]
    t_max = max(f.shape[0] for f in feats)
    x = np.zeros((len(feats), t_max, dim), np.float32)
    mask = np.zeros((len(feats), t_max), bool)
    for i, f in enumerate(feats):
        if f.ndim != 2 or f.shape[1] != dim or f.shape[0] == 0:
            raise SelectionError(f"episode {i}: features have shape {f.shape}, expected [T>0, {dim}]")
        norm = np.linalg.norm(f, axis=-1, keepdims=True)
        x[i, : len(f)] = f / np.maximum(norm, 1e-8)
        mask[i, : len(f)] = True
    return x, mask


@functools.partial(jax.jit, static_argnames=("block",))
def _coverage(x, mask, block: int):
    n, t, f = x.shape
    n_pad = -(-n // block) * block
    xp = jnp.pad(x, ((0, n_pad - n), (0, 0), (0, 0)))
    mp = jnp.pad(mask, ((0, n_pad - n), (0, 0)))
    cols = x.reshape(n * t, f)
    col_mask = mask.reshape(n * t)

    def one_block(args):
        xb, mb = args  # [block, T, F], [block, T]
        sim = jnp.einsum("btf,cf->btc", xb, cols, preferred_element_type=jnp.float32)  # [block, T, N*T]
        sim = jnp.where(col_mask[None, None], sim, -jnp.inf).reshape(block, t, n, t)
        nearest = 1.0 - jnp.max(sim, axis=-1)  # min_τ d(e_t^m, e_τ^n): [block, T, N]
        nearest = jnp.where(mb[:, :, None], nearest, -jnp.inf)
        return jnp.max(nearest, axis=1)  # max_t: [block, N]

    rows = (xp.reshape(n_pad // block, block, t, f), mp.reshape(n_pad // block, block, t))
    out = jax.lax.map(one_block, rows).reshape(n_pad, n)[:n]
    return jnp.maximum(out, 0.0)


def coverage_matrix(features: Sequence[np.ndarray] | tuple[np.ndarray, np.ndarray], *, block: int = 0,
                    frame_stride: int = 1, max_block_bytes: int = 256 << 20) -> np.ndarray:
    """Δ [N, N] with Δ[m, n] = max_t min_τ d(e_t^m, e_τ^n) (cosine distance; Δ[m, m] = 0).

    ``features`` is a list of per-episode [T_i, F] arrays (or the output of `pack_features`).
    ``block`` episodes of rows are processed at a time (0 = as many as fit ``max_block_bytes``).
    """
    x, mask = features if isinstance(features, tuple) else pack_features(features, frame_stride)
    n, t, _ = x.shape
    if block <= 0:
        block = int(max(1, min(n, max_block_bytes // max(1, 4 * t * t * n))))
    return np.asarray(_coverage(jnp.asarray(x), jnp.asarray(mask), int(block)))


def core_set_radius(delta: np.ndarray, selected: Sequence[int]) -> float:
    """ψ(C) = max_{m∉C} min_{n∈C} Δ(O_m, O_n) (0 when every episode is selected)."""
    selected = list(selected)
    if not selected:
        return float("inf")
    rest = np.setdiff1d(np.arange(delta.shape[0]), selected)
    if rest.size == 0:
        return 0.0
    return float(np.max(np.min(delta[np.ix_(rest, selected)], axis=1)))


def greedy_core_set(delta: np.ndarray, budget: int, *, seed: int = 0, already: Sequence[int] = ()) -> list[int]:
    """Greedy minimisation of ψ: repeatedly add the episode c minimising ψ(C ∪ {c}).

    ``already`` (e.g. episodes labeled by hand earlier) start in C and are not returned.
    Ties are broken by a permutation drawn from ``seed``: the result is deterministic for a seed.
    Returns the ``budget`` newly chosen episode indices in the order chosen.
    """
    delta = np.asarray(delta, np.float64)
    n = delta.shape[0]
    already = sorted({int(i) for i in already})
    if any(not 0 <= i < n for i in already):
        raise SelectionError(f"already-selected episode indices must lie in [0, {n})")
    free = n - len(already)
    if budget < 1:
        raise SelectionError(f"--budget={budget}: expected at least 1 episode")
    if budget > free:
        raise SelectionError(f"--budget={budget} is larger than the {free} episodes available "
                             f"({n} in the dataset, {len(already)} already labeled)")
    priority = np.random.default_rng(seed).permutation(n)  # lower = preferred among ties
    in_c = np.zeros(n, bool)
    in_c[already] = True
    # cover[m] = min_{n∈C} Δ(m, n); +inf while C is empty.
    cover = np.min(delta[:, already], axis=1) if already else np.full(n, np.inf)
    chosen = []
    for _ in range(budget):
        cand = np.flatnonzero(~in_c)
        # new_cover[c, m] = min(cover[m], Δ(m, c)); ψ(C ∪ {c}) = max over m ∉ C ∪ {c}.
        new_cover = np.minimum(cover[None, :], delta[:, cand].T)
        outside = ~in_c[None, :] & (np.arange(n)[None, :] != cand[:, None])
        psi = np.max(np.where(outside, new_cover, -np.inf), axis=1)
        psi = np.round(psi, 9)  # float noise must not beat the seed's tie-break
        best = cand[np.lexsort((priority[cand], psi))[0]]
        chosen.append(int(best))
        in_c[best] = True
        cover = np.minimum(cover, delta[:, best])
    return chosen


def random_selection(num_episodes: int, budget: int, *, seed: int = 0, already: Sequence[int] = ()) -> list[int]:
    """The ablation's baseline: ``budget`` episodes uniformly at random (deterministic for a seed)."""
    already = {int(i) for i in already}
    free = [i for i in range(num_episodes) if i not in already]
    if budget < 1:
        raise SelectionError(f"--budget={budget}: expected at least 1 episode")
    if budget > len(free):
        raise SelectionError(f"--budget={budget} is larger than the {len(free)} episodes available "
                             f"({num_episodes} in the dataset, {len(already)} already labeled)")
    rng = np.random.default_rng(seed)
    return [int(free[i]) for i in rng.permutation(len(free))[:budget]]
