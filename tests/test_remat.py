"""model.vision.remat: the vision encoder recomputes its GroupNorms, ReLUs and max-pool in the backward
pass (sage_jax.models.remat). Same parameters, same gradients, less memory held for the backward pass."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sage_jax.models.remat import checkpoint_part
from sage_jax.models.sage import SAGE, ModelSpec, encode_frames, init_params

SPEC = ModelSpec(cameras=("camera0", "wrist"), proprio_dim=7, action_dim=7, num_stages=3, n_obs_steps=2,
                 horizon=16, vision_widths=(8, 16), vision_blocks=(2, 1), num_keypoints=8,
                 vision_feature_dim=16, use_diffusion=False)


def _init(spec):
    return jax.jit(lambda r: init_params(SAGE(spec), r, {"camera0": (24, 24, 3), "wrist": (24, 24, 3)}))(
        jax.random.PRNGKey(0))


def _loss_and_grads(spec, params, images, proprio):
    loss = lambda p: jnp.sum(jnp.sin(encode_frames(SAGE(spec), p, images, proprio)))  # noqa: E731
    return jax.jit(jax.value_and_grad(loss))(params)


@pytest.mark.parametrize("matmul_dtype", ["float32", "bfloat16"])
def test_remat_gives_the_same_loss_and_gradients(matmul_dtype):
    spec = dataclasses.replace(SPEC, matmul_dtype=matmul_dtype)
    params = _init(spec)
    images = {c: jax.random.uniform(jax.random.PRNGKey(i), (3, 2, 24, 24, 3), minval=-1, maxval=1)
              for i, c in enumerate(spec.cameras)}
    proprio = jax.random.normal(jax.random.PRNGKey(5), (3, 2, 7))
    v0, g0 = _loss_and_grads(spec, params, images, proprio)
    v1, g1 = _loss_and_grads(dataclasses.replace(spec, vision_remat=True), params, images, proprio)
    np.testing.assert_allclose(v1, v0, rtol=1e-6)
    assert jax.tree.structure(g1) == jax.tree.structure(g0)
    # the same sums in another order; in bfloat16 that can round a recomputed operand the other way
    tol = 2e-6 if matmul_dtype == "float32" else 1e-4
    for a, b in zip(jax.tree.leaves(g0), jax.tree.leaves(g1)):
        np.testing.assert_allclose(b, a, rtol=0, atol=tol * float(jnp.max(jnp.abs(a))) + 1e-7)
    assert max(float(jnp.max(jnp.abs(a))) for a in jax.tree.leaves(g0["vision_wrist"])) > 0


def test_encoder_parameter_names_are_those_of_earlier_checkpoints():
    params = _init(SPEC)
    assert sorted(params["vision_camera0"]) == ["BasicBlock_0", "BasicBlock_1", "BasicBlock_2",
                                                "Conv_0", "Conv_1", "Dense_0", "GroupNorm_0"]
    assert sorted(params["vision_camera0"]["BasicBlock_2"]) == ["Conv_0", "Conv_1", "Conv_2", "GroupNorm_0",
                                                                "GroupNorm_1", "GroupNorm_2"]
    assert params["vision_camera0"]["Conv_0"]["kernel"].shape == (7, 7, 3, 8)


def _temp_bytes(fn, *args):
    return jax.jit(fn).lower(*args).compile().memory_analysis().temp_size_in_bytes


def test_recomputation_waits_for_the_backward_pass():
    """Three parts of four matmul + tanh layers (4 MiB activations): checkpoint_part holds the parts'
    inputs and one part's recomputed activations at a time. (Plain ``jax.checkpoint`` does not get there
    on XLA's CPU backend, which recomputes everything right after the forward pass: 56 MiB of
    temporaries here against 48 MiB without checkpointing, and 24 MiB with checkpoint_part.)"""
    x = jax.random.normal(jax.random.PRNGKey(0), (4096, 256), jnp.float32)
    ws = [jax.random.normal(jax.random.PRNGKey(i + 1), (256, 256)) / 16 for i in range(4)]

    def part(h, ws):
        for w in ws:
            h = jnp.tanh(h @ w)
        return h

    def grads(f):
        def loss(x, ws):
            h = x
            for _ in range(3):
                h = f(h, ws)
            return jnp.sum(h)
        return jax.grad(loss, argnums=(0, 1))

    plain = _temp_bytes(grads(part), x, ws)
    ours = _temp_bytes(grads(checkpoint_part(part)), x, ws)
    assert ours < 0.75 * plain, (ours, plain)
    for a, b in zip(jax.tree.leaves(jax.jit(grads(part))(x, ws)), jax.tree.leaves(jax.jit(grads(checkpoint_part(part)))(x, ws))):
        np.testing.assert_allclose(b, a, rtol=0, atol=2e-6 * float(jnp.max(jnp.abs(a))))
