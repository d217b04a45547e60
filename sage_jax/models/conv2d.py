"""The vision encoder's 2-D convolution with its kernel gradient computed as chunked im2col matmuls.

`conv2d` is a drop-in for ``lax.conv_general_dilated`` (NHWC input, HWIO kernel, no dilation, no
groups), passed to ``flax.linen.Conv(conv_general_dilated=...)`` so the parameters keep flax's names and
shapes. Its forward pass and its input gradient are XLA's. Its kernel gradient is not: XLA's CPU backend
computes a convolution's kernel gradient several times slower than the same arithmetic as matmuls. Over
the 128 frames of dp_reference at batch 64 (measured here, 2 cores):

    layer                               XLA      chunked im2col
    stem 7x7 stride 2, 84 -> 42, 3->64  347 ms   69 ms
    3x3, 21 x 21, 64 -> 64              127 ms   54 ms
    3x3 stride 2, 21 -> 11, 64 -> 128    46 ms   21 ms
    3x3, 11 x 11, 128 -> 128             72 ms   46 ms
    3x3, 3 x 3, 512 -> 512               30 ms   30 ms (XLA's is kept below 6 x 6 outputs)

On a GPU the convolution is XLA's throughout (its kernel gradient there is the vendor library's).

dK = sum over output positions of patch^T dY. The patches of a few images at a time (about 4 MB, so a
chunk stays in cache) are built from the kernel's shifted views, and a scan over the chunks adds up
their matmuls; the full patch matrix (133 MB for the stem) is never built.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import lax

_DIMS = ("NHWC", "HWIO", "NHWC")
_PATCH_BYTES = 4 * 2 ** 20  # patches per chunk
_MIN_OUTPUT_POSITIONS = 36  # below 6 x 6 outputs XLA's kernel gradient is as fast


def _on_cpu() -> bool:
    return jax.default_backend() == "cpu"


def _pairs(padding, n_spatial: int):
    if isinstance(padding, str):
        return None
    pairs = tuple((int(lo), int(hi)) for lo, hi in padding)
    return pairs if len(pairs) == n_spatial else None


def conv2d(inputs, kernel, window_strides, padding, lhs_dilation=None, rhs_dilation=None,
           dimension_numbers=None, feature_group_count: int = 1, precision=None):
    """``lax.conv_general_dilated`` with the chunked im2col kernel gradient where it applies (on a CPU, 4-D
    NHWC input, explicit padding, no dilation, no groups, at least 6 x 6 outputs); XLA's otherwise."""
    plain = functools.partial(lax.conv_general_dilated, inputs, kernel, window_strides, padding,
                              lhs_dilation=lhs_dilation, rhs_dilation=rhs_dilation,
                              dimension_numbers=dimension_numbers, feature_group_count=feature_group_count,
                              precision=precision)
    pads = _pairs(padding, 2) if inputs.ndim == 4 and kernel.ndim == 4 else None
    undilated = all(d == 1 for d in (lhs_dilation or (1, 1))) and all(d == 1 for d in (rhs_dilation or (1, 1)))
    nhwc = dimension_numbers is None or lax.conv_dimension_numbers(inputs.shape, kernel.shape, dimension_numbers) \
        == lax.conv_dimension_numbers(inputs.shape, kernel.shape, _DIMS)
    if pads is None or not undilated or feature_group_count != 1 or not nhwc or not _on_cpu():
        return plain()
    strides = tuple(int(s) for s in window_strides)
    out_h, out_w = output_size(inputs.shape[1:3], kernel.shape[:2], strides, pads)
    if out_h * out_w < _MIN_OUTPUT_POSITIONS:
        return plain()
    return _conv2d(inputs, kernel, strides, pads)


def output_size(hw, window_hw, strides, pads):
    """Output (height, width) of a window of ``window_hw`` slid with ``strides`` over ``hw`` padded by ``pads``."""
    return tuple((n + lo + hi - k) // s + 1 for n, k, s, (lo, hi) in zip(hw, window_hw, strides, pads))


def window_views(xp, window_hw, strides, out_hw):
    """The window's strided views of a padded [N, H, W, C], row-major: view (i, j) holds input
    (stride * a + i, stride * b + j) at output (a, b)."""
    (kh, kw), (sh, sw), (oh, ow) = window_hw, strides, out_hw
    return [xp[:, i:i + sh * (oh - 1) + 1:sh, j:j + sw * (ow - 1) + 1:sw] for i in range(kh) for j in range(kw)]


def _xla_conv(x, kernel, strides, pads):
    return lax.conv_general_dilated(x, kernel, strides, pads, dimension_numbers=_DIMS)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def _conv2d(x, kernel, strides, pads):
    return _xla_conv(x, kernel, strides, pads)


def _conv2d_fwd(x, kernel, strides, pads):
    return _xla_conv(x, kernel, strides, pads), (x, kernel)


def _patches(x, kernel_hw, strides, pads, out_hw):
    """[n, H, W, C] -> [n * out_h * out_w, kh * kw * C], columns in the HWIO kernel's (i, j, c) order."""
    xp = jnp.pad(x, ((0, 0), pads[0], pads[1], (0, 0)))
    views = window_views(xp, kernel_hw, strides, out_hw)
    return jnp.concatenate(views, axis=-1).reshape(-1, kernel_hw[0] * kernel_hw[1] * x.shape[-1])


def kernel_gradient(x, dy, kernel_shape, strides, pads):
    """dK [kh, kw, C_in, C_out] of the convolution of x [N, H, W, C_in] whose output gradient is dy."""
    kh, kw, cin, cout = kernel_shape
    n, oh, ow, _ = dy.shape
    per_image = oh * ow * kh * kw * cin * 4
    chunk = max(1, min(n, _PATCH_BYTES // max(per_image, 1)))
    pad_n = -n % chunk  # zero images add nothing to the sum
    if pad_n:
        x = jnp.pad(x, ((0, pad_n), (0, 0), (0, 0), (0, 0)))
        dy = jnp.pad(dy, ((0, pad_n), (0, 0), (0, 0), (0, 0)))
    xs = x.reshape((-1, chunk) + x.shape[1:])
    dys = dy.reshape((-1, chunk) + dy.shape[1:])

    def add_chunk(total, chunk_xy):
        xc, dyc = chunk_xy
        p = _patches(xc, (kh, kw), strides, pads, (oh, ow))
        return total + lax.dot_general(p, dyc.reshape(-1, cout).astype(p.dtype), (((0,), (0,)), ((), ()))), None

    total, _ = lax.scan(add_chunk, jnp.zeros((kh * kw * cin, cout), jnp.float32), (xs, dys))
    return total.reshape(kernel_shape)


def _conv2d_bwd(strides, pads, residuals, dy):
    x, kernel = residuals
    (dx,) = jax.linear_transpose(lambda z: _xla_conv(z, kernel, strides, pads), x)(dy)
    dk = kernel_gradient(x, dy, kernel.shape, strides, pads).astype(kernel.dtype)
    return dx, dk


_conv2d.defvjp(_conv2d_fwd, _conv2d_bwd)
