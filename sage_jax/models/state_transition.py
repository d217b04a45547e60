"""State transition network (DESIGN §4): infers the hidden stage ŝ_t from the current
observation feature e_t and its own previous estimate ŝ_{t-1}.

    h_{t-1} = Enc_state(ŝ_{t-1})
    γ, β    = MLP(h_{t-1})
    m_t     = λ1 (e_t ⊙ γ + β) + (1 − λ1) e_t          (film_fusion)
    ŝ_t     = softmax(MLP_proj(m_t))                    (state head)

`state_recurrence` scans this over a window of frames with ``lax.scan``; the vision
encoder runs batched outside the scan.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import flax.linen as nn

from sage_jax.models.layers import MLP


def film_fusion(e, gamma, beta, lambda1: float):
    """FiLM fusion (SAGE): m_t = λ1 (e_t ⊙ γ + β) + (1 − λ1) e_t."""
    return lambda1 * (e * gamma + beta) + (1.0 - lambda1) * e


class StateTransition(nn.Module):
    """Parameters of Enc_state, the FiLM generator and the state head."""

    num_stages: int
    feature_dim: int  # dimension of e_t
    hidden_dim: int = 128
    lambda1: float = 0.8

    def setup(self):
        self.state_encoder = MLP((self.hidden_dim, self.hidden_dim))
        self.film_generator = MLP((self.hidden_dim, 2 * self.feature_dim))
        self.state_head = MLP((self.hidden_dim, self.num_stages))

    def __call__(self, prev_stage_probs, e):
        """(ŝ_{t-1} [B, K], e_t [B, D]) -> (m_t [B, D], stage logits [B, K])."""
        h = self.state_encoder(prev_stage_probs)
        delta_gamma, beta = jnp.split(self.film_generator(h), 2, axis=-1)
        m = film_fusion(e, 1.0 + delta_gamma, beta, self.lambda1)
        return m, self.state_head(m)


TransitionFn = Callable[[jax.Array, jax.Array], tuple[jax.Array, jax.Array]]


def state_recurrence(transition: TransitionFn, e_seq, initial_probs, teacher_probs=None, use_own_estimate=None):
    """Scan the state transition over time.

    Args:
      transition: (ŝ_prev [B, K], e [B, D]) -> (m [B, D], logits [B, K]), a pure function of its inputs.
      e_seq: [B, L, D] observation features of L consecutive frames.
      initial_probs: [B, K] previous-stage input of the first frame.
      teacher_probs: optional [B, L, K] labels q_t; teacher forcing feeds q_{t-1} as the previous stage.
      use_own_estimate: optional bool [B, L]: where True (scheduled sampling) feed the model's own
        ŝ_{t-1} instead of the label. Ignored without ``teacher_probs``.

    Returns: m [B, L, D], logits [B, L, K], final ŝ [B, K].
    """
    b, length, _ = e_seq.shape
    xs_e = jnp.swapaxes(e_seq, 0, 1)
    if teacher_probs is None:
        prev_label = jnp.zeros((length,) + initial_probs.shape, initial_probs.dtype)
        own = jnp.ones((length, b), bool)
    else:
        shifted = jnp.concatenate([initial_probs[:, None], teacher_probs[:, :-1]], axis=1)
        prev_label = jnp.swapaxes(shifted, 0, 1)
        own = jnp.zeros((length, b), bool) if use_own_estimate is None else jnp.swapaxes(use_own_estimate, 0, 1)
    # The first frame always takes initial_probs (label or reset prior).
    own = own.at[0].set(False)
    prev_label = prev_label.at[0].set(initial_probs)

    def body(prev_estimate, xs):
        e, label, own_t = xs
        prev = jnp.where(own_t[:, None], prev_estimate, label)
        m, logits = transition(prev, e)
        return jax.nn.softmax(logits, axis=-1), (m, logits)

    final, (m, logits) = jax.lax.scan(body, initial_probs, (xs_e, prev_label, own))
    return jnp.swapaxes(m, 0, 1), jnp.swapaxes(logits, 0, 1), final


def state_loss(logits, target_probs, mask=None):
    """KL(q_t ‖ ŝ_t) averaged over frames (equals cross-entropy minus label entropy; CE for hard labels)."""
    log_p = jax.nn.log_softmax(logits, axis=-1)
    q = target_probs
    kl = jnp.sum(jnp.where(q > 0, q * (jnp.log(jnp.where(q > 0, q, 1.0)) - log_p), 0.0), axis=-1)
    if mask is None:
        return jnp.mean(kl)
    return jnp.sum(kl * mask) / jnp.maximum(jnp.sum(mask), 1.0)
