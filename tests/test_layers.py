"""The im2col 1-D convolutions equal XLA's convolutions with PyTorch semantics; the 2-D convolution with
the chunked im2col kernel gradient and the max-pool with its own gradient equal XLA's."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sage_jax.models.layers import Conv1d, ConvTranspose1dX2
import flax.linen as nn

from sage_jax.models import conv2d as conv2d_module
from sage_jax.models.vision import max_pool, spatial_softmax


def reference_conv(x, kernel, bias, stride, pad):
    out = jax.lax.conv_general_dilated(x, kernel, (stride,), [(pad, pad)], dimension_numbers=("NWC", "WIO", "NWC"))
    return out + bias


@pytest.mark.parametrize("length,k,stride,pad", [(16, 5, 1, 2), (4, 5, 1, 2), (16, 3, 2, 1), (8, 1, 1, 0)])
def test_conv1d_matches_lax(length, k, stride, pad):
    x = jax.random.normal(jax.random.PRNGKey(0), (3, length, 6))
    layer = Conv1d(5, k, stride=stride, padding=pad)
    params = layer.init(jax.random.PRNGKey(1), x)
    got = layer.apply(params, x)
    want = reference_conv(x, params["params"]["kernel"], params["params"]["bias"], stride, pad)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_conv_transpose_matches_pytorch_definition():
    """ConvTranspose1d(k=4, s=2, p=1): y[o] = sum_{i,k: o = 2i - 1 + k} x[i] W[k], written as loops."""
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 5, 3))
    layer = ConvTranspose1dX2(4)
    params = layer.init(jax.random.PRNGKey(1), x)
    w, b = np.asarray(params["params"]["kernel"]), np.asarray(params["params"]["bias"])
    xn = np.asarray(x)
    want = np.zeros((2, 10, 4)) + b
    for i in range(5):
        for kk in range(4):
            o = 2 * i - 1 + kk
            if 0 <= o < 10:
                want[:, o] += xn[:, i] @ w[kk]
    np.testing.assert_allclose(layer.apply(params, x), want, rtol=1e-5, atol=1e-5)


def test_spatial_softmax_finds_peak():
    maps = jnp.full((1, 9, 9, 2), -50.0)
    maps = maps.at[0, 0, 8, 0].set(50.0).at[0, 4, 4, 1].set(50.0)  # (row 0, col 8) and the centre
    kp = np.asarray(spatial_softmax(maps))
    np.testing.assert_allclose(kp[0, 0], [1.0, -1.0], atol=1e-4)  # x right, y top
    np.testing.assert_allclose(kp[0, 1], [0.0, 0.0], atol=1e-4)


@pytest.mark.parametrize("size", [(9, 9), (10, 7), (42, 42)])
def test_max_pool_matches_reduce_window_values_and_gradient_after_relu(size):
    """The stem's pool (3x3, stride 2, pad 1) and its hand-written gradient: the same values and the same
    gradient as differentiating flax's reduce_window pool, ties included (after the ReLU, zeros tie)."""
    h, w = size
    pre = jax.random.normal(jax.random.PRNGKey(0), (2, h, w, 3))
    want = nn.max_pool(jax.nn.relu(pre), (3, 3), (2, 2), padding=((1, 1), (1, 1)))
    got = max_pool(jax.nn.relu(pre), 3, 2, 1)
    assert got.shape == want.shape == (2, (h - 1) // 2 + 1, (w - 1) // 2 + 1, 3)
    np.testing.assert_array_equal(got, want)
    weights = jax.random.normal(jax.random.PRNGKey(1), want.shape)
    g_want = jax.grad(lambda p: (nn.max_pool(jax.nn.relu(p), (3, 3), (2, 2), padding=((1, 1), (1, 1))) * weights).sum())(pre)
    g_got = jax.grad(lambda p: (max_pool(jax.nn.relu(p), 3, 2, 1) * weights).sum())(pre)
    assert float(jnp.abs(g_want).sum()) > 0
    np.testing.assert_allclose(g_got, g_want, rtol=1e-6, atol=1e-6)
    # without the ReLU in front: ties of equal values get the whole gradient at the first of them
    tied = jnp.round(pre * 2) / 2
    g_want = jax.grad(lambda p: (nn.max_pool(p, (3, 3), (2, 2), padding=((1, 1), (1, 1))) * weights).sum())(tied)
    g_got = jax.grad(lambda p: (max_pool(p, 3, 2, 1) * weights).sum())(tied)
    np.testing.assert_allclose(g_got, g_want, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("size,k,stride,pad,chunk_images", [(12, 3, 1, 1, 2), (13, 3, 2, 1, 2), (16, 7, 2, 3, 3),
                                                             (12, 3, 1, 1, 8)])
def test_conv2d_values_and_both_gradients_match_xla(monkeypatch, size, k, stride, pad, chunk_images):
    """Chunks of `chunk_images` images over a batch of 5: with 2 and 3 the last chunk is padded with zero
    images; with 8 it is one chunk of the whole batch."""
    x = jax.random.normal(jax.random.PRNGKey(0), (5, size, size, 3))
    kernel = jax.random.normal(jax.random.PRNGKey(1), (k, k, 3, 4)) * 0.2
    per_image = (((size + 2 * pad - k) // stride + 1) ** 2) * k * k * 3 * 4
    monkeypatch.setattr(conv2d_module, "_PATCH_BYTES", per_image * chunk_images)
    args = ((stride, stride), ((pad, pad), (pad, pad)))
    dims = ("NHWC", "HWIO", "NHWC")

    def ours(x, w):
        return conv2d_module.conv2d(x, w, *args, dimension_numbers=dims)

    def xla(x, w):
        return jax.lax.conv_general_dilated(x, w, *args, dimension_numbers=dims)

    y = xla(x, kernel)
    assert y.shape[1] * y.shape[2] >= conv2d_module._MIN_OUTPUT_POSITIONS  # the custom gradient is used
    np.testing.assert_allclose(ours(x, kernel), y, rtol=1e-5, atol=1e-5)
    dy = jax.random.normal(jax.random.PRNGKey(2), y.shape)
    got = jax.vjp(ours, x, kernel)[1](dy)
    want = jax.vjp(xla, x, kernel)[1](dy)
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-4)


def test_conv2d_uses_xla_convolution_off_the_cpu(monkeypatch):
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 12, 12, 3))
    kernel = jax.random.normal(jax.random.PRNGKey(1), (3, 3, 3, 4))

    def grad_jaxpr():
        loss = lambda w: conv2d_module.conv2d(x, w, (1, 1), ((1, 1), (1, 1)), dimension_numbers=("NHWC", "HWIO", "NHWC")).sum()  # noqa: E731
        return str(jax.make_jaxpr(jax.grad(loss))(kernel))

    assert "scan" in grad_jaxpr()  # the chunked kernel gradient
    monkeypatch.setattr(conv2d_module, "_on_cpu", lambda: False)
    assert "scan" not in grad_jaxpr() and "conv_general_dilated" in grad_jaxpr()


def test_conv2d_in_flax_keeps_the_parameters_and_falls_back_where_it_does_not_apply():
    import jax.numpy as jnp
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 9, 9, 3))
    for kwargs in ({"padding": 1}, {"padding": "SAME"}, {"padding": 1, "kernel_dilation": (2, 2)}):
        ours, plain = nn.Conv(4, (3, 3), conv_general_dilated=conv2d_module.conv2d, **kwargs), nn.Conv(4, (3, 3), **kwargs)
        params = plain.init(jax.random.PRNGKey(1), x)
        assert jax.tree.map(jnp.shape, ours.init(jax.random.PRNGKey(1), x)) == jax.tree.map(jnp.shape, params)
        np.testing.assert_allclose(ours.apply(params, x), plain.apply(params, x), rtol=1e-5, atol=1e-5)
        g_ours = jax.grad(lambda p: (ours.apply(p, x) ** 2).sum())(params)
        g_plain = jax.grad(lambda p: (plain.apply(p, x) ** 2).sum())(params)
        np.testing.assert_allclose(g_ours["params"]["kernel"], g_plain["params"]["kernel"], rtol=1e-4, atol=1e-4)
