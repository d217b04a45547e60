"""Activation recomputation ("remat") that XLA's CPU backend keeps where it is put.

``jax.checkpoint`` marks what to recompute and guards the recomputation with an optimisation barrier on
the saved values. XLA's CPU pipeline removes that barrier before it schedules, and then runs the
recomputation as early as it can: right after the forward pass, fused into the forward ops. The
recomputed activations are then alive through the whole backward pass, and nothing is saved.

`recompute_after_cotangent` makes the recomputation depend on the output's cotangent (``0 * g[0]`` is
added to every saved value; XLA does not fold ``x * 0`` for floats), so a part is recomputed only when
the backward pass reaches it. `checkpoint_part` is the two together, for one part of a network.

dp_reference's train step at batch 64 (`sage_jax.models.vision.encoder_apply`, the stem and each residual
block one part, their convolution outputs saved), XLA temporaries: float32 1017 MB without
checkpointing, 1029 MB with ``jax.checkpoint`` around the whole encoder, 595 MB with `checkpoint_part`
per part; bfloat16 matmuls 1178 MB without, 750 MB with.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def recompute_after_cotangent(fn):
    """``fn`` (typically ``jax.checkpoint``-ed) whose backward pass starts only once the cotangent of its
    output exists: every floating-point value saved for it gets ``0 * g[0]`` added (a scalar broadcast
    that XLA fuses into the value's first use in the backward pass)."""

    @jax.custom_vjp
    def wrapped(*args):
        return fn(*args)

    def fwd(*args):
        return jax.vjp(fn, *args)  # the vjp function is a pytree (jax.tree_util.Partial) of the saved values

    def bwd(vjp_fn, g):
        leaves, tree = jax.tree.flatten(vjp_fn)
        zero = 0.0 * jax.tree.leaves(g)[0].reshape(-1)[0]
        leaves = [leaf + zero.astype(leaf.dtype) if jnp.issubdtype(leaf.dtype, jnp.floating) else leaf
                  for leaf in leaves]
        return jax.tree.unflatten(tree, leaves)(g)

    wrapped.defvjp(fwd, bwd)
    return wrapped


def checkpoint_part(fn, *saved_names: str):
    """``fn`` keeping, for its backward pass, only its inputs and the values named ``saved_names``
    (``jax.ad_checkpoint.checkpoint_name``), and recomputing the rest when the backward pass reaches it."""
    policy = jax.checkpoint_policies.save_only_these_names(*saved_names)
    return recompute_after_cotangent(jax.checkpoint(fn, policy=policy))
