"""Soft labels (SAGE) and the KL state loss."""

import jax.numpy as jnp
import numpy as np
import pytest

from sage_jax.labeling.soft_labels import delta_frames, soft_labels
from sage_jax.models.state_transition import state_loss


def test_delta_zero_gives_hard_labels():
    stages = np.array([0, 0, 1, 1, 1, 2, 2])
    np.testing.assert_array_equal(soft_labels(stages, 3, 0), np.eye(3, dtype=np.float32)[stages])


def test_interpolation_values_around_a_boundary():
    stages = np.array([0] * 10 + [1] * 10)  # boundary t* = 10
    d = 4
    q = soft_labels(stages, 2, d)
    # q_t = (δ − t + t*)/(2δ) · s_{t*−1} + (t − t* + δ)/(2δ) · s_{t*}
    for t in range(10 - d, 10 + d + 1):
        w_after = (t - 10 + d) / (2 * d)
        np.testing.assert_allclose(q[t], [1 - w_after, w_after], atol=1e-6)
    np.testing.assert_allclose(q[10 - d], [1, 0])  # t* − δ: all previous stage
    np.testing.assert_allclose(q[10 + d], [0, 1])  # t* + δ: all next stage
    np.testing.assert_allclose(q[10], [0.5, 0.5])
    np.testing.assert_allclose(q[:10 - d], np.eye(2)[[0] * (10 - d)])  # untouched outside the window
    np.testing.assert_allclose(q.sum(-1), 1.0, atol=1e-6)


def test_delta_in_seconds_uses_fps():
    assert delta_frames(1.0, 60.0) == 60  # the paper's best δ
    assert delta_frames(0.3, 10.0) == 3
    assert delta_frames(0.0, 10.0) == 0
    with pytest.raises(ValueError):
        delta_frames(-0.1, 10.0)


def test_kl_loss_matches_reference_and_is_ce_for_hard_labels():
    rng = np.random.default_rng(0)
    logits = rng.normal(size=(5, 3)).astype(np.float32)
    q = soft_labels(np.array([0, 0, 1, 1, 2]), 3, 1)
    p = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        ref = np.mean(np.sum(np.where(q > 0, q * (np.log(q) - np.log(p)), 0), -1))
    np.testing.assert_allclose(float(state_loss(jnp.asarray(logits), jnp.asarray(q))), ref, rtol=1e-5)
    hard = np.eye(3)[[0, 1, 2, 2, 0]]
    ce = np.mean(-np.sum(hard * np.log(p), -1))
    np.testing.assert_allclose(float(state_loss(jnp.asarray(logits), jnp.asarray(hard))), ce, rtol=1e-5)
