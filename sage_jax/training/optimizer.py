"""AdamW with cosine warm-up and gradient clipping, and the EMA of the weights (DESIGN §5)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax


def learning_rate_schedule(train_cfg):
    """Linear warm-up to ``lr`` over ``warmup_steps``, then cosine decay to 0 at ``steps`` (stepped per batch)."""
    warmup = min(int(train_cfg.warmup_steps), max(int(train_cfg.steps) - 1, 0))
    return optax.warmup_cosine_decay_schedule(0.0, float(train_cfg.lr), warmup, max(int(train_cfg.steps), warmup + 1), 0.0)


def make_optimizer(train_cfg) -> optax.GradientTransformation:
    b1, b2 = train_cfg.betas
    parts = []
    if train_cfg.grad_clip > 0:
        parts.append(optax.clip_by_global_norm(float(train_cfg.grad_clip)))
    parts.append(optax.adamw(learning_rate_schedule(train_cfg), b1=float(b1), b2=float(b2), eps=1e-8,
                             weight_decay=float(train_cfg.weight_decay)))
    return optax.chain(*parts)


def ema_decay(step, power: float = 0.75, max_decay: float = 0.9999):
    """Diffusion Policy's EMA warm-up: decay = 1 − (1 + step)^(−power), clamped to [0, max_decay]."""
    step = jnp.asarray(step, jnp.float32)
    return jnp.clip(1.0 - (1.0 + step) ** (-power), 0.0, max_decay)


def ema_update(ema_params, params, decay):
    return jax.tree.map(lambda e, p: decay * e + (1.0 - decay) * p, ema_params, params)
