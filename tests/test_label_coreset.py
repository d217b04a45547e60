"""Core-set selection: coverage Δ against a brute-force reference, greedy ψ, determinism, bad budgets."""

import itertools

import numpy as np
import pytest

from sage_jax.labeling import coreset


def _features(n=9, seed=0, dim=6):
    rng = np.random.default_rng(seed)
    return [rng.normal(size=(int(rng.integers(4, 12)), dim)).astype(np.float32) for _ in range(n)]


def _reference_delta(feats):
    unit = [f / np.linalg.norm(f, axis=1, keepdims=True) for f in feats]
    n = len(unit)
    out = np.zeros((n, n))
    for m, k in itertools.product(range(n), range(n)):
        d = 1.0 - unit[m] @ unit[k].T  # cosine distance [T_m, T_k]
        out[m, k] = d.min(axis=1).max()  # max_t min_τ
    return out


@pytest.mark.parametrize("block_frames", [16, 32, 48, 0])
def test_coverage_matches_brute_force_for_any_block(block_frames):
    feats = _features() + [np.ones((40, 6), np.float32)]  # an episode longer than two tiles
    delta = coreset.coverage_matrix(feats, block_frames=block_frames)
    np.testing.assert_allclose(delta, _reference_delta(feats), atol=1e-5)
    np.testing.assert_allclose(np.diag(delta), 0.0, atol=1e-5)


def test_frame_stride_subsamples_each_episode():
    feats = _features(n=5, seed=4)
    np.testing.assert_allclose(coreset.coverage_matrix(feats, frame_stride=2),
                               _reference_delta([f[::2] for f in feats]), atol=1e-5)


def test_greedy_minimises_psi_each_step():
    delta = _reference_delta(_features(n=8, seed=1))
    chosen = coreset.greedy_core_set(delta, 3, seed=0)
    for k in range(1, 4):
        prefix = chosen[:k - 1]
        best = min(coreset.core_set_radius(delta, prefix + [c]) for c in range(8) if c not in prefix)
        assert coreset.core_set_radius(delta, chosen[:k]) == pytest.approx(best, abs=1e-8)
    # full budget covers everything
    assert coreset.core_set_radius(delta, coreset.greedy_core_set(delta, 8)) == 0.0


def test_greedy_picks_one_of_each_cluster():
    rng = np.random.default_rng(0)
    centres = np.eye(4, 8)
    feats = [centres[i % 4] + 0.01 * rng.normal(size=(6, 8)) for i in range(12)]
    chosen = coreset.greedy_core_set(coreset.coverage_matrix(feats), 4, seed=3)
    assert sorted(c % 4 for c in chosen) == [0, 1, 2, 3]


def test_deterministic_for_a_seed_and_respects_already_labeled():
    delta = coreset.coverage_matrix(_features(n=10, seed=2))
    a = coreset.greedy_core_set(delta, 4, seed=5)
    assert a == coreset.greedy_core_set(delta, 4, seed=5)
    b = coreset.greedy_core_set(delta, 3, seed=5, already=[a[0]])
    assert a[0] not in b
    assert coreset.random_selection(10, 4, seed=1) == coreset.random_selection(10, 4, seed=1)
    assert len(set(coreset.random_selection(10, 10, seed=1))) == 10


@pytest.mark.parametrize("budget", [0, 11])
def test_bad_budget_is_a_clear_error(budget):
    delta = np.zeros((10, 10))
    with pytest.raises(coreset.SelectionError, match="budget"):
        coreset.greedy_core_set(delta, budget)
    with pytest.raises(coreset.SelectionError, match="budget"):
        coreset.random_selection(10, budget)
    with pytest.raises(coreset.SelectionError, match="larger than the 8 episodes"):
        coreset.greedy_core_set(delta, 9, already=[0, 1])
