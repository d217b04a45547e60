"""Core-set active learning (SAGE, DESIGN §4): which episodes should a person label?

Frame features e_t come from a vision encoder trained with the diffusion loss only (no
stage; `features.py`). With the cosine distance d,

    episode coverage   Δ(O_m, O_n) = max_t min_τ d(e_t^m, e_τ^n)        (how badly n covers m)
    core-set radius    ψ(C)        = max_{m ∉ C} min_{n ∈ C} Δ(O_m, O_n)

and b episodes are chosen greedily, each step adding the episode that makes ψ smallest.

`coverage_matrix` is one jitted program that walks over blocks of frames with
``lax.map``: memory is O(block · S) for S frames in all, never the full [S, S]
frame-distance matrix. Episodes are concatenated in tiles of 16 frames rather than
padded to the longest one, so unequal lengths cost little extra work.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np


class SelectionError(ValueError):
    """Impossible selection request (budget, episode set); nothing is written."""


TILE = 16  # frames per tile: episodes are padded to a multiple of this, not to the longest episode


@dataclasses.dataclass(frozen=True)
class PackedFeatures:
    """All frames of all episodes as unit vectors, concatenated with little padding.

    frames [S, F] (each episode padded to a multiple of TILE frames), mask [S] (real frames),
    episode_tiles [N, max_tiles] (tile indices of each episode; -1 = none).
    """

    frames: np.ndarray
    mask: np.ndarray
    episode_tiles: np.ndarray

    @property
    def num_episodes(self) -> int:
        return self.episode_tiles.shape[0]


def pack_features(features: Sequence[np.ndarray], frame_stride: int = 1) -> PackedFeatures:
    """Per-episode [T_i, F] features (every ``frame_stride``-th frame) -> `PackedFeatures`."""
    if not len(features):
        raise SelectionError("no episodes to select from")
    feats = [np.asarray(f, np.float32)[::max(1, int(frame_stride))] for f in features]
    dim = feats[0].shape[-1]
    for i, f in enumerate(feats):
        if f.ndim != 2 or f.shape[1] != dim or f.shape[0] == 0:
            raise SelectionError(f"episode {i}: features have shape {f.shape}, expected [T>0, {dim}]")
    tiles = [-(-len(f) // TILE) for f in feats]
    frames = np.zeros((sum(tiles) * TILE, dim), np.float32)
    mask = np.zeros(sum(tiles) * TILE, bool)
    episode_tiles = np.full((len(feats), max(tiles)), -1, np.int32)
    start = 0
    for i, (f, n) in enumerate(zip(feats, tiles)):
        norm = np.linalg.norm(f, axis=-1, keepdims=True)
        frames[start * TILE:start * TILE + len(f)] = f / np.maximum(norm, 1e-8)
        mask[start * TILE:start * TILE + len(f)] = True
        episode_tiles[i, :n] = np.arange(start, start + n)
        start += n
    return PackedFeatures(frames, mask, episode_tiles)


def _episode_max(per_tile, episode_tiles):
    """[..., n_tiles] maxima per tile -> [..., N] maxima per episode (tile -1 contributes -inf)."""
    padded = jnp.concatenate([per_tile, jnp.full(per_tile.shape[:-1] + (1,), -jnp.inf, per_tile.dtype)], -1)
    return jnp.max(padded[..., episode_tiles], axis=-1)  # index -1 picks the -inf column


@functools.partial(jax.jit, static_argnames=("block_frames",))
def _coverage(frames, mask, episode_tiles, block_frames: int):
    s, f = frames.shape
    n_tiles = s // TILE
    s_pad = -(-s // block_frames) * block_frames
    rows = jnp.pad(frames, ((0, s_pad - s), (0, 0))).reshape(s_pad // block_frames, block_frames, f)
    row_mask = jnp.pad(mask, (0, s_pad - s)).reshape(s_pad // block_frames, block_frames)

    def one_block(args):
        xb, mb = args  # [R, F], [R]
        sim = jnp.dot(xb, frames.T, preferred_element_type=jnp.float32)  # [R, S]
        sim = jnp.where(mask[None], sim, -jnp.inf)
        tile_max = jnp.max(sim.reshape(block_frames, n_tiles, TILE), -1)  # [R, n_tiles]
        nearest = 1.0 - _episode_max(tile_max, episode_tiles)  # min_τ d(e_t, O_n): [R, N]
        nearest = jnp.where(mb[:, None], nearest, -jnp.inf)
        return jnp.max(nearest.reshape(block_frames // TILE, TILE, -1), 1)  # per row tile: [R / TILE, N]

    per_row_tile = jax.lax.map(one_block, (rows, row_mask)).reshape(s_pad // TILE, -1)[:n_tiles]  # [n_tiles, N]
    delta = _episode_max(per_row_tile.T, episode_tiles).T  # max_t over each row episode: [N, N]
    return jnp.maximum(delta, 0.0)


def coverage_matrix(features: Sequence[np.ndarray] | PackedFeatures, *, block_frames: int = 0,
                    frame_stride: int = 1, max_block_bytes: int = 64 << 20) -> np.ndarray:
    """Δ [N, N] with Δ[m, n] = max_t min_τ d(e_t^m, e_τ^n) (cosine distance; Δ[m, m] = 0).

    ``features`` is a list of per-episode [T_i, F] arrays (or `pack_features`'s output). Rows are
    processed ``block_frames`` frames at a time (a multiple of TILE; 0 = as many as keep the
    [block, all frames] similarity block under ``max_block_bytes``), so memory stays bounded.
    """
    packed = features if isinstance(features, PackedFeatures) else pack_features(features, frame_stride)
    s = packed.frames.shape[0]
    if block_frames <= 0:
        block_frames = max_block_bytes // max(1, 4 * s)
    block_frames = int(max(TILE, min(-(-s // TILE) * TILE, block_frames // TILE * TILE)))
    return np.asarray(_coverage(jnp.asarray(packed.frames), jnp.asarray(packed.mask),
                                jnp.asarray(packed.episode_tiles), block_frames))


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
