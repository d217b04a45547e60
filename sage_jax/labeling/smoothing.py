"""Offline smoothing of auto labels: labeling may use the future, the policy may not.

The online recurrence gives ŝ_t from frames ≤ t. Offline, the whole episode is known,
so an HMM pass over it can fix frames that only later evidence disambiguates. The
per-frame probabilities ŝ_t serve as scaled emission likelihoods; the stage prior is
a transition matrix in which stages only advance (``left_to_right``: k → k or k+1, the
last stage absorbing) or follow the task's known cycle (``cycle``: k → k or (k+1) mod K).

    forward_backward(probs, A, π) -> posterior marginals [T, K]
    viterbi(probs, A, π)          -> the most probable stage sequence [T]

The ``io_`` variants use the state network itself as an input–output HMM: fed each one-hot
previous stage i, it gives P(s_t = j | s_{t-1} = i, e_t) for every frame, and the prior only
says which moves are allowed. Both are chains of log potentials solved by `chain_posterior`
and `chain_viterbi`.

Caveat of the ``io_`` variants: a network trained with soft labels (δ > 0) learnt to cross a
boundary as a ramp of mixed previous stages, so fed a one-hot previous stage it advances with only
about 1/(2δ) per frame; the chain then under-advances (sort_blocks, b = 20, δ = 1 s: 48–72% against
99% online). They suit hard-label (δ = 0) models; ``forward_backward``/``viterbi`` suit either.
"""

from __future__ import annotations

import numpy as np

PRIORS = ("left_to_right", "cycle")
METHODS = ("none", "forward_backward", "viterbi", "io_forward_backward", "io_viterbi")


def transition_matrix(num_stages: int, prior: str = "left_to_right", switch_prob: float = 0.05) -> np.ndarray:
    """A[i, j] = P(s_t = j | s_{t-1} = i) of the stage prior."""
    if prior not in PRIORS:
        raise ValueError(f"stage prior {prior!r}: expected one of {PRIORS}")
    if not 0.0 < switch_prob < 1.0:
        raise ValueError(f"switch_prob must lie in (0, 1), got {switch_prob}")
    k = num_stages
    a = np.zeros((k, k))
    for i in range(k):
        nxt = i + 1 if i + 1 < k else (0 if prior == "cycle" else None)
        if nxt is None or nxt == i:
            a[i, i] = 1.0
        else:
            a[i, i], a[i, nxt] = 1.0 - switch_prob, switch_prob
    return a


def _log(x, floor=1e-6):
    return np.log(np.maximum(np.asarray(x, np.float64), floor))


def _log_support(p):
    """log p with -inf where p == 0 (impossible transitions stay impossible)."""
    p = np.asarray(p, np.float64)
    return np.where(p > 0, np.log(np.where(p > 0, p, 1.0)), -np.inf)


def _initial(num_stages: int, initial_stage: int | None) -> np.ndarray:
    if initial_stage is None:
        return np.full(num_stages, 1.0 / num_stages)
    return np.eye(num_stages)[initial_stage]


def _logsumexp(x, axis):
    m = np.max(x, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):  # log 0 = -inf for unreachable stages
        return np.squeeze(m, axis) + np.log(np.sum(np.exp(x - m), axis=axis))


def chain_posterior(psi0, psi) -> np.ndarray:
    """Marginals [T, K] of a chain with log potentials psi0 [K] (frame 0) and psi [T-1, K, K] (i -> j)."""
    t_len, k = psi.shape[0] + 1, psi0.shape[0]
    alpha = np.empty((t_len, k))
    alpha[0] = psi0
    for t in range(1, t_len):
        alpha[t] = _logsumexp(alpha[t - 1][:, None] + psi[t - 1], 0)
    beta = np.zeros((t_len, k))
    for t in range(t_len - 2, -1, -1):
        beta[t] = _logsumexp(psi[t] + beta[t + 1][None, :], 1)
    post = alpha + beta
    post -= _logsumexp(post, 1)[:, None]
    return np.exp(post).astype(np.float32)


def chain_viterbi(psi0, psi) -> np.ndarray:
    """The highest-scoring path [T] (int32) of the same chain."""
    t_len, k = psi.shape[0] + 1, psi0.shape[0]
    score = np.asarray(psi0, np.float64)
    back = np.zeros((t_len, k), np.int64)
    for t in range(1, t_len):
        cand = score[:, None] + psi[t - 1]  # [from, to]
        back[t] = np.argmax(cand, 0)
        score = cand[back[t], np.arange(k)]
    path = np.empty(t_len, np.int32)
    path[-1] = int(np.argmax(score))
    for t in range(t_len - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


def hmm_potentials(probs, transition, initial_stage: int | None = 0, floor: float = 1e-6):
    """HMM with emissions ∝ ``probs`` [T, K] and the prior ``transition``: ψ_t(i, j) = log A_ij + log p_t(j)."""
    log_e = _log(probs, floor)
    k = log_e.shape[1]
    psi0 = _log_support(_initial(k, initial_stage)) + log_e[0]
    return psi0, _log_support(transition)[None] + log_e[1:, None, :]


def io_potentials(transitions, prior_support, initial_stage: int = 0, floor: float = 1e-6):
    """Input–output HMM from the state network itself: ``transitions`` [T, K, K] holds
    P(s_t = j | s_{t-1} = i, e_t) (the network fed a one-hot previous stage i); the prior only
    restricts which moves are allowed (``prior_support`` [K, K] > 0)."""
    log_t = _log(transitions, floor)
    return log_t[0, initial_stage], log_t[1:] + _log_support(prior_support > 0)[None]


def forward_backward(probs, transition, initial_stage: int | None = 0, floor: float = 1e-6) -> np.ndarray:
    """Posterior P(s_t | all frames) [T, K] with emissions ∝ ``probs`` [T, K]."""
    return chain_posterior(*hmm_potentials(probs, transition, initial_stage, floor))


def viterbi(probs, transition, initial_stage: int | None = 0, floor: float = 1e-6) -> np.ndarray:
    """Most probable stage path [T] (int32) with emissions ∝ ``probs`` [T, K]."""
    return chain_viterbi(*hmm_potentials(probs, transition, initial_stage, floor))


def smooth(probs, method: str, prior: str = "left_to_right", switch_prob: float = 0.05,
           initial_stage: int | None = 0, transitions=None) -> tuple[np.ndarray, np.ndarray]:
    """(stage [T] int32, confidence [T] float32) from online probs [T, K] with ``method`` in METHODS.

    ``forward_backward``/``viterbi``: an HMM on the online ŝ_t with the stage prior. ``io_*``: the
    network's own conditional transitions ``transitions`` [T, K, K] with the prior's allowed moves.
    Confidence is the probability of the chosen stage: the online ŝ_t for ``none``, else the posterior
    marginal.
    """
    probs = np.asarray(probs, np.float32)
    if method not in METHODS:
        raise ValueError(f"smoothing {method!r}: expected one of {METHODS}")
    if method == "none":
        stage = np.argmax(probs, -1).astype(np.int32)
        return stage, probs[np.arange(len(stage)), stage]
    a = transition_matrix(probs.shape[1], prior, switch_prob)
    if method.startswith("io_"):
        if transitions is None:
            raise ValueError(f"smoothing {method!r} needs the network's per-frame transitions (label apply keeps them)")
        psi = io_potentials(np.asarray(transitions), a, 0 if initial_stage is None else initial_stage)
    else:
        psi = hmm_potentials(probs, a, initial_stage)
    post = chain_posterior(*psi)
    stage = chain_viterbi(*psi) if method.endswith("viterbi") else np.argmax(post, -1).astype(np.int32)
    return stage, np.clip(post[np.arange(len(stage)), stage], 0.0, 1.0).astype(np.float32)
