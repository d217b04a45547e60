"""Offline smoothing: forward–backward against brute-force enumeration, Viterbi, stage priors."""

import itertools

import numpy as np
import pytest

from sage_jax.labeling import smoothing


def _brute_force(probs, a, initial):
    t_len, k = probs.shape
    post = np.zeros((t_len, k))
    best, best_path = -1.0, None
    for path in itertools.product(range(k), repeat=t_len):
        if path[0] != initial:
            continue
        w = probs[0, path[0]]
        for t in range(1, t_len):
            w *= a[path[t - 1], path[t]] * probs[t, path[t]]
        for t, s in enumerate(path):
            post[t, s] += w
        if w > best:
            best, best_path = w, path
    return post / post.sum(1, keepdims=True), np.array(best_path)


@pytest.mark.parametrize("prior", ["left_to_right", "cycle"])
def test_forward_backward_and_viterbi_match_enumeration(prior):
    rng = np.random.default_rng(0)
    probs = rng.dirichlet(np.ones(3), size=6)
    a = smoothing.transition_matrix(3, prior, 0.3)
    post_ref, path_ref = _brute_force(probs, a, 0)
    np.testing.assert_allclose(smoothing.forward_backward(probs, a, 0), post_ref, atol=1e-5)
    np.testing.assert_array_equal(smoothing.viterbi(probs, a, 0), path_ref)


def test_transition_priors():
    lr = smoothing.transition_matrix(4, "left_to_right", 0.1)
    assert lr[3, 3] == 1.0 and lr[3, 0] == 0.0 and lr[0, 1] == pytest.approx(0.1)
    cyc = smoothing.transition_matrix(4, "cycle", 0.1)
    assert cyc[3, 0] == pytest.approx(0.1)
    np.testing.assert_allclose(lr.sum(1), 1.0)
    np.testing.assert_allclose(cyc.sum(1), 1.0)
    with pytest.raises(ValueError):
        smoothing.transition_matrix(3, "backwards")


def test_smoothing_removes_flicker_and_never_goes_back():
    truth = np.array([0] * 10 + [1] * 10 + [2] * 10)
    probs = np.full((30, 3), 0.1)
    probs[np.arange(30), truth] = 0.8
    probs[5] = [0.1, 0.1, 0.8]  # a spurious jump ahead
    probs[15] = [0.8, 0.1, 0.1]  # and one back
    online, _ = smoothing.smooth(probs, "none")
    assert (online != truth).sum() == 2
    for method in ("forward_backward", "viterbi"):
        stage, conf = smoothing.smooth(probs, method, "left_to_right", 0.05)
        np.testing.assert_array_equal(stage, truth)
        assert np.all(np.diff(stage) >= 0) and conf.min() >= 0 and conf.max() <= 1


def test_io_hmm_matches_enumeration_and_uses_later_evidence():
    rng = np.random.default_rng(1)
    t_len, k = 6, 3
    trans = rng.dirichlet(np.ones(k), size=(t_len, k))  # P(s_t = j | s_{t-1} = i, e_t)
    support = smoothing.transition_matrix(k, "left_to_right", 0.5)
    psi0, psi = smoothing.io_potentials(trans, support, 0)
    post = np.zeros((t_len, k))
    best, best_path = -1.0, None
    for path in itertools.product(range(k), repeat=t_len):
        w = trans[0, 0, path[0]]
        for t in range(1, t_len):
            w *= trans[t, path[t - 1], path[t]] * (support[path[t - 1], path[t]] > 0)
        for t, s in enumerate(path):
            post[t, s] += w
        if w > best:
            best, best_path = w, path
    np.testing.assert_allclose(smoothing.chain_posterior(psi0, psi), post / post.sum(1, keepdims=True), atol=1e-5)
    np.testing.assert_array_equal(smoothing.chain_viterbi(psi0, psi), best_path)

    # A hesitant switch the online argmax never takes: P(advance | stage 0) = 0.45 at frame 5, but
    # staying in stage 0 afterwards is unlikely (0.3 per frame) while stage 1 is sure of itself.
    t_len = 12
    trans = np.zeros((t_len, 2, 2))
    trans[:, 0] = [0.99, 0.01]
    trans[:, 1] = [0.01, 0.99]
    trans[5, 0] = [0.55, 0.45]
    trans[6:, 0] = [0.3, 0.7]
    probs = np.zeros((t_len, 2))
    probs[:] = [0.99, 0.01]
    probs[6:] = [0.3, 0.7]
    stage, _ = smoothing.smooth(probs, "io_viterbi", "left_to_right", transitions=trans)
    np.testing.assert_array_equal(stage, [0] * 5 + [1] * 7)
    with pytest.raises(ValueError, match="needs the network's per-frame transitions"):
        smoothing.smooth(probs, "io_viterbi")
