"""model.matmul_dtype="bfloat16": the convolutions' matmuls in bfloat16 with float32 accumulation give the
float32 values and gradients within bfloat16 rounding, keep every product of the gradient in the form
XLA's fast bfloat16 path takes, keep the parameters float32, and train the synthetic task."""

import json
import re

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sage_jax.models import conv2d as conv2d_module
from sage_jax.models.conv2d import conv2d
from sage_jax.models.layers import Conv1d, ConvTranspose1dX2
from sage_jax.models.matmul import tap_matmul
from sage_jax.models.precision import check_matmul_dtype
from sage_jax.models.unet import ConditionalUnet1D

BF16_REL = 2e-2  # bfloat16 keeps 8 mantissa bits: ~0.4% per operand, sums of many products average out


def _rel(a, b):
    return float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))


def _values_and_grads(fn, *args):
    y, vjp = jax.vjp(fn, *args)
    cotangent = jax.random.normal(jax.random.PRNGKey(7), y.shape)
    return (y,) + vjp(cotangent)


@pytest.mark.parametrize("offsets,stride,out_len", [((-2, -1, 0, 1, 2), 1, 8), ((-1, 0, 1), 2, 4),
                                                    ((0, -1), 1, 8), ((1, 0), 1, 8), ((0,), 1, 8)])
def test_tap_matmul_in_bfloat16_matches_float32_values_and_gradients(offsets, stride, out_len):
    x = jax.random.normal(jax.random.PRNGKey(0), (3, 8, 6))
    w = jax.random.normal(jax.random.PRNGKey(1), (len(offsets) * 6, 5))
    want = _values_and_grads(lambda a, b: tap_matmul(a, b, offsets, stride, out_len), x, w)
    got = _values_and_grads(lambda a, b: tap_matmul(a, b, offsets, stride, out_len, "bfloat16"), x, w)
    for g, f in zip(got, want):
        assert g.dtype == jnp.float32 and g.shape == f.shape
        assert _rel(g, f) < BF16_REL
    # and the float32 form is the convolution it stands for
    xn, wn = np.asarray(x), np.asarray(w).reshape(len(offsets), 6, 5)
    loops = np.zeros((3, out_len, 5))
    for t in range(out_len):
        for k, o in enumerate(offsets):
            if 0 <= stride * t + o < 8:
                loops[:, t] += xn[:, stride * t + o] @ wn[k]
    np.testing.assert_allclose(want[0], loops, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("size,k,stride,pad,chunk_bytes", [
    ((12, 12), 3, 1, 1, None), ((12, 12), 3, 2, 1, None), ((13, 11), 7, 2, 3, None), ((5, 5), 3, 1, 1, None),
    ((12, 12), 3, 1, 1, 2000), ((12, 12), 3, 2, 1, 2000)])  # tiny chunks: several chunks and zero images
def test_conv2d_in_bfloat16_matches_xla_values_and_both_gradients(monkeypatch, size, k, stride, pad, chunk_bytes):
    if chunk_bytes:
        monkeypatch.setattr(conv2d_module, "_PATCH_BYTES", chunk_bytes)
    x = jax.random.normal(jax.random.PRNGKey(0), (5,) + size + (8,))
    kernel = jax.random.normal(jax.random.PRNGKey(1), (k, k, 8, 16))
    pads, dims = ((pad, pad), (pad, pad)), ("NHWC", "HWIO", "NHWC")
    want = _values_and_grads(
        lambda a, b: jax.lax.conv_general_dilated(a, b, (stride, stride), pads, dimension_numbers=dims), x, kernel)
    got = _values_and_grads(
        lambda a, b: conv2d(a, b, (stride, stride), pads, dimension_numbers=dims, matmul_dtype="bfloat16"), x, kernel)
    for g, f in zip(got, want):
        assert g.dtype == jnp.float32 and g.shape == f.shape
        assert _rel(g, f) < BF16_REL


_DOT = re.compile(r"stablehlo\.dot_general[^\n]*?contracting_dims = \[(\d+)\] x \[(\d+)\][^\n]*?"
                  r": \(tensor<([^>]*)>, tensor<([^>]*)>\) -> tensor<([^>]*)>")


def _dots(fn, *args):
    text = jax.jit(fn).lower(*args).as_text()
    dots = _DOT.findall(text)
    assert dots, "no dot_general found"
    return dots


def test_every_product_of_the_unet_gradient_is_in_the_fast_bfloat16_form():
    """bf16 x bf16 -> f32, the left operand contracted over its last axis (the form XLA's YNNPACK path
    takes; anything else is converted to float32 and runs slower than float32)."""
    net = ConditionalUnet1D(action_dim=3, down_dims=(16, 32), step_embed_dim=8, matmul_dtype="bfloat16")
    x, t, c = jnp.ones((2, 8, 3)), jnp.zeros((2,), jnp.int32), jnp.ones((2, 5))
    params = net.init(jax.random.PRNGKey(0), x, t, c)
    conv_dots = 0
    for lhs_c, rhs_c, lhs, rhs, out in _dots(jax.grad(lambda p: jnp.sum(net.apply(p, x, t, c) ** 2)), params):
        if "bf16" not in lhs + rhs:
            continue  # the Dense layers (step embedding, FiLM) stay float32
        conv_dots += 1
        lhs_rank = lhs.count("x")
        assert lhs.endswith("bf16") and rhs.endswith("bf16") and out.endswith("f32"), (lhs, rhs, out)
        assert int(lhs_c) == lhs_rank - 1, f"left operand contracted over axis {lhs_c} of {lhs}"
    assert conv_dots >= 3 * 2 * 8  # forward, input and weight gradient of every conv layer


def test_every_product_of_the_conv2d_gradient_is_in_the_fast_bfloat16_form():
    x = jnp.ones((4, 10, 10, 8))
    kernel = jnp.ones((3, 3, 8, 16))
    for stride in (1, 2):
        loss = lambda a, b: jnp.sum(conv2d(a, b, (stride, stride), ((1, 1), (1, 1)),  # noqa: E731
                                           dimension_numbers=("NHWC", "HWIO", "NHWC"), matmul_dtype="bfloat16") ** 2)
        dots = _dots(jax.grad(loss, argnums=(0, 1)), x, kernel)
        assert len(dots) == 3
        for lhs_c, _, lhs, rhs, out in dots:
            assert lhs.endswith("bf16") and rhs.endswith("bf16") and out.endswith("f32")
            assert int(lhs_c) == lhs.count("x") - 1


def test_layers_keep_float32_parameters_and_the_same_tree_in_bfloat16():
    x = jnp.ones((2, 8, 4))
    for make in (lambda md: Conv1d(6, 5, matmul_dtype=md), lambda md: ConvTranspose1dX2(6, md)):
        p32 = make("float32").init(jax.random.PRNGKey(0), x)
        p16 = make("bfloat16").init(jax.random.PRNGKey(0), x)
        assert jax.tree.structure(p32) == jax.tree.structure(p16)
        assert all(leaf.dtype == jnp.float32 for leaf in jax.tree.leaves(p16))
        assert make("bfloat16").apply(p16, x).dtype == jnp.float32


def test_conv2d_in_flax_with_bfloat16_matmuls_keeps_float32_parameters():
    conv = nn.Conv(4, (3, 3), padding=1, use_bias=False,
                   conv_general_dilated=lambda *a, **k: conv2d(*a, **k, matmul_dtype="bfloat16"))
    params = conv.init(jax.random.PRNGKey(0), jnp.ones((2, 8, 8, 3)))
    assert params["params"]["kernel"].dtype == jnp.float32
    assert conv.apply(params, jnp.ones((2, 8, 8, 3))).dtype == jnp.float32


def test_bfloat16_training_follows_the_float32_losses(tmp_path, synthetic_dataset):
    """30 steps of the tiny config from the same initialisation: the bfloat16 run's losses stay within a
    few percent of the float32 run's, and both learn."""
    from conftest import _train

    losses = {}
    for md in ("float32", "bfloat16"):
        workdir = _train(tmp_path / md, synthetic_dataset, **{
            "train.steps": 30, "train.log_every": 1, "train.checkpoint_every": 30, "train.eval_episodes": 0,
            "model.unet.down_dims": (16, 32, 64), "model.vision.widths": (8, 16), "train.batch_size": 8,
            "model.matmul_dtype": md})
        rows = [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]
        losses[md] = np.array([r["loss"] for r in rows if "loss" in r])
    f32, b16 = losses["float32"], losses["bfloat16"]
    assert len(f32) == len(b16) == 30
    np.testing.assert_allclose(b16, f32, rtol=0.05)
    assert b16[-5:].mean() < 0.8 * b16[:5].mean() and f32[-5:].mean() < 0.8 * f32[:5].mean()


@pytest.mark.long  # 8.5 minutes here (1200 steps); passed on 2026-12-13
def test_sage_trained_with_bfloat16_matmuls_resolves_the_ambiguity(tmp_path_factory, synthetic_dataset):
    """The synthetic task's claim (tests/test_ambiguity.py) holds for a model trained with
    model.matmul_dtype="bfloat16", and its checkpoint keeps float32 weights and the setting."""
    from conftest import AMBIGUITY_STEPS, _train_long
    from test_ambiguity import held_out_scores

    from sage_jax.policy import Policy
    workdir = _train_long(tmp_path_factory.mktemp("sage_bf16"), synthetic_dataset,
                     **{"train.steps": AMBIGUITY_STEPS, "train.eval_episodes": 0, "model.matmul_dtype": "bfloat16"})
    policy = Policy.load(workdir)
    assert policy.model.spec.matmul_dtype == "bfloat16"
    assert all(leaf.dtype == jnp.float32 for leaf in jax.tree.leaves(policy.params))
    scores = held_out_scores(workdir, synthetic_dataset)
    print(f"\nSAGE, bfloat16 matmuls: {scores}")
    assert scores["stage_accuracy"] >= 0.99
    assert scores["heads_for_stage_target"] >= 0.9
    assert scores["chunk_error"] < 0.7 * scores["mode_spread"]


def test_conv2d_without_dimension_numbers_is_lax_default_layout():
    """No dimension_numbers means lax's NCHW / OIHW, as for lax.conv_general_dilated itself."""
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 3, 9, 9))
    kernel = jax.random.normal(jax.random.PRNGKey(1), (4, 3, 3, 3))
    want = jax.lax.conv_general_dilated(x, kernel, (1, 1), ((1, 1), (1, 1)))
    for md in ("float32", "bfloat16"):
        np.testing.assert_allclose(conv2d(x, kernel, (1, 1), ((1, 1), (1, 1)), matmul_dtype=md), want, rtol=1e-5)


def test_an_unknown_matmul_dtype_is_refused_with_the_choices():
    with pytest.raises(ValueError, match=r"model.matmul_dtype='float16'.*float32, bfloat16"):
        check_matmul_dtype("float16")


def test_bfloat16_inference_weights_give_the_float32_unet_output():
    """precision.inference_weights: the UNet with its conv kernels stored bfloat16, output channels first
    (kernel_t, even_t/odd_t), computes what the float32 UNet does, within bfloat16 rounding."""
    from sage_jax.models.precision import inference_weights
    net = ConditionalUnet1D(action_dim=3, down_dims=(16, 32, 64), step_embed_dim=8)
    x = jax.random.normal(jax.random.PRNGKey(1), (2, 8, 3))
    t, c = jnp.array([3, 40]), jax.random.normal(jax.random.PRNGKey(2), (2, 5))
    params = net.init(jax.random.PRNGKey(0), x, t, c)["params"]
    stored = inference_weights({"noise_predictor": params}, "bfloat16")["noise_predictor"]
    leaves = jax.tree_util.tree_flatten_with_path(stored)[0]
    names = {str(path[-1].key) for path, _ in leaves}
    assert {"kernel_t", "even_t", "odd_t"} <= names
    assert all(v.dtype == jnp.bfloat16 for path, v in leaves if str(path[-1].key).endswith("_t"))
    assert _rel(net.apply({"params": stored}, x, t, c), net.apply({"params": params}, x, t, c)) < BF16_REL


def _small_unet():
    net = ConditionalUnet1D(action_dim=3, down_dims=(16, 32, 64), step_embed_dim=8)
    x = jax.random.normal(jax.random.PRNGKey(1), (2, 8, 3))
    t, c = jnp.array([3, 40]), jax.random.normal(jax.random.PRNGKey(2), (2, 5))
    return net, net.init(jax.random.PRNGKey(0), x, t, c)["params"], x, t, c


def test_quantize_rows_rounds_each_row_to_its_own_scale():
    from sage_jax.models.layers import quantize_rows
    rows = jnp.concatenate([jax.random.normal(jax.random.PRNGKey(0), (3, 50)) * jnp.array([[0.01], [1.0], [300.0]]),
                            jnp.zeros((1, 50))])
    q, scale = quantize_rows(rows)
    assert q.dtype == jnp.int8 and scale.shape == (4, 1)
    np.testing.assert_allclose(scale[:3, 0], jnp.max(jnp.abs(rows[:3]), 1) / 127, rtol=1e-6)
    assert float(scale[3, 0]) == 1.0 and not np.any(np.asarray(q[3]))  # an all-zero row stays zero
    assert np.all(np.abs(np.asarray(q[:3])).max(1) == 127)
    err = np.abs(np.asarray(q, np.float32) * np.asarray(scale) - np.asarray(rows))
    assert np.all(err <= np.asarray(scale) / 2 + 1e-7)


INT8_REL = 0.1  # weights and activations both on 255 levels of their row's (channel's) largest magnitude; 4.6 % measured
# for this UNet all int8 (its 16-64 channels average few rounding errors), 1.9 % with its smaller kernels bfloat16


def test_int8_inference_weights_give_nearly_the_float32_unet_output():
    """weights_dtype="int8": the kernels of at least int8_min_size weights are int8 with a float32 scale per
    output channel, the others bfloat16; the UNet output stays within int8 rounding of float32's."""
    from sage_jax.models.precision import inference_weights
    net, params, x, t, c = _small_unet()
    want = net.apply({"params": params}, x, t, c)
    for min_size in (0, 2000):
        stored = inference_weights({"noise_predictor": params}, "int8", int8_min_size=min_size)["noise_predictor"]
        leaves = {"/".join(str(p.key) for p in path): v for path, v in jax.tree_util.tree_flatten_with_path(stored)[0]}
        kernels = {k: v for k, v in leaves.items() if k.endswith("_t")}
        int8 = {k for k, v in kernels.items() if v.dtype == jnp.int8}
        assert int8 == {k for k, v in kernels.items() if v.size >= min_size}
        assert all(kernels[k].dtype == jnp.bfloat16 for k in set(kernels) - int8)
        assert all(leaves[k + "_scale"].shape == (kernels[k].shape[0],) and leaves[k + "_scale"].dtype == jnp.float32
                   for k in int8)
        assert not any(k.endswith("_scale") and k[:-6] not in int8 for k in leaves)
        assert _rel(net.apply({"params": stored}, x, t, c), want) < INT8_REL
    assert 0 < len(int8) < len(kernels)  # min_size=2000 splits this UNet's kernels between the two dtypes
    # the default size bound leaves a UNet this small all bfloat16
    default = inference_weights({"noise_predictor": params}, "int8")["noise_predictor"]
    assert all(v.dtype != jnp.int8 for v in jax.tree.leaves(default))


def test_precomputed_films_give_the_unet_output():
    """block_films computes every residual block's FiLM vector from the parameters as the UNet does, and
    the UNet called with them (its step MLP and FiLM layers skipped) gives the same output."""
    from sage_jax.models.unet import block_films, films_per_step
    net, params, x, t, c = _small_unet()
    films = block_films(params, t, c, 8)
    n_blocks = sum(1 for k in params if k.startswith("ConditionalResidualBlock1D_"))
    assert len(films) == n_blocks == 12  # 2 per level down, 2 in the middle, 2 per level up
    np.testing.assert_allclose(net.apply({"params": params}, x, None, None, films),
                               net.apply({"params": params}, x, t, c), rtol=1e-5, atol=1e-6)
    # per (step, row): [S, B, 2C], row b of step s is block_films of (ts[s], c[b])
    ts = jnp.array([90, 40, 0])
    per_step = films_per_step(params, ts, c, 8)
    assert [f.shape for f in per_step] == [(3, 2) + f.shape[1:] for f in films]
    one = block_films(params, jnp.array([40, 40]), c, 8)
    for f, g in zip(per_step, one):
        np.testing.assert_allclose(f[1], g, rtol=1e-5, atol=1e-6)
