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

With ``matmul_dtype="bfloat16"`` (``model.matmul_dtype``; `sage_jax.models.matmul` says why and in which
form) all three products are bfloat16 matmuls over chunks of images: the forward pass patches(x) W, the
input gradient as g convolved with the flipped kernel (stride 1; patch gradients scattered back for
stride 2), the kernel gradient as patches^T(x) g built from a channel-first copy of each chunk. This path
is taken at every output size, on a CPU only.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import lax

from sage_jax.models.matmul import as_bits, dot, from_bits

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
           dimension_numbers=None, feature_group_count: int = 1, precision=None, *, matmul_dtype: str = "float32"):
    """``lax.conv_general_dilated`` with the chunked im2col kernel gradient where it applies (on a CPU, 4-D
    NHWC input, explicit padding, no dilation, no groups, at least 6 x 6 outputs), or with
    ``matmul_dtype="bfloat16"`` entirely as bfloat16 matmuls (on a CPU, at any output size); XLA's
    otherwise."""
    plain = functools.partial(lax.conv_general_dilated, inputs, kernel, window_strides, padding,
                              lhs_dilation=lhs_dilation, rhs_dilation=rhs_dilation,
                              dimension_numbers=dimension_numbers, feature_group_count=feature_group_count,
                              precision=precision)
    pads = _pairs(padding, 2) if inputs.ndim == 4 and kernel.ndim == 4 else None
    undilated = all(d == 1 for d in (lhs_dilation or (1, 1))) and all(d == 1 for d in (rhs_dilation or (1, 1)))
    nhwc = dimension_numbers is not None and lax.conv_dimension_numbers(  # lax's default layout is NCHW
        inputs.shape, kernel.shape, dimension_numbers) == lax.conv_dimension_numbers(inputs.shape, kernel.shape, _DIMS)
    if pads is None or not undilated or feature_group_count != 1 or not nhwc or not _on_cpu():
        return plain()
    strides = tuple(int(s) for s in window_strides)
    out_h, out_w = output_size(inputs.shape[1:3], kernel.shape[:2], strides, pads)
    if matmul_dtype != "float32":
        return _conv2d_mixed(inputs, kernel, strides, pads, matmul_dtype)
    if out_h * out_w < _MIN_OUTPUT_POSITIONS:
        return plain()
    return _conv2d(inputs, kernel, strides, pads)


def output_size(hw, window_hw, strides, pads):
    """Output (height, width) of a window of ``window_hw`` slid with ``strides`` over ``hw`` padded by ``pads``."""
    return tuple((n + lo + hi - k) // s + 1 for n, k, s, (lo, hi) in zip(hw, window_hw, strides, pads))


def window_views(xp, window_hw, strides, out_hw, axes=(1, 2)):
    """The window's strided views of a padded [N, H, W, C] (its spatial ``axes``), row-major: view (i, j)
    holds input (stride * a + i, stride * b + j) at output (a, b)."""
    (kh, kw), (sh, sw), (oh, ow) = window_hw, strides, out_hw
    ah, aw = axes
    views = []
    for i in range(kh):
        rows = lax.slice_in_dim(xp, i, i + sh * (oh - 1) + 1, sh, axis=ah)
        views += [lax.slice_in_dim(rows, j, j + sw * (ow - 1) + 1, sw, axis=aw) for j in range(kw)]
    return views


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


def _image_chunks(n: int, out_hw, kernel_shape, itemsize: int) -> int:
    """Images per chunk so that a chunk's patches take about _PATCH_BYTES (they then stay in cache)."""
    kh, kw, cin, _ = kernel_shape
    return max(1, min(n, _PATCH_BYTES // max(out_hw[0] * out_hw[1] * kh * kw * cin * itemsize, 1)))


def _split(a, chunk: int):
    """[N, ...] -> [ceil(N / chunk), chunk, ...] with zero images appended (they add nothing to a sum)."""
    pad_n = -a.shape[0] % chunk
    if pad_n:
        a = jnp.pad(a, ((0, pad_n),) + ((0, 0),) * (a.ndim - 1))
    return a.reshape((-1, chunk) + a.shape[1:])


def _merge(a, n: int):
    return a.reshape((-1,) + a.shape[2:])[:n]


def kernel_gradient(x, dy, kernel_shape, strides, pads):
    """dK [kh, kw, C_in, C_out] of the convolution of x [N, H, W, C_in] whose output gradient is dy."""
    kh, kw, cin, cout = kernel_shape
    n, oh, ow, _ = dy.shape
    chunk = _image_chunks(n, (oh, ow), kernel_shape, 4)
    xs, dys = _split(x, chunk), _split(dy, chunk)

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



@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3, 4))
def _conv2d_mixed(x, kernel, strides, pads, matmul_dtype):
    """The convolution as bfloat16 matmuls (`sage_jax.models.matmul`): y = patches(x) W; the input
    gradient as the convolution of g with the flipped kernel (stride 1) or patches scattered back
    (stride > 1); the kernel gradient as patches^T(x) g from a channel-first copy of x."""
    return _conv2d_mixed_fwd(x, kernel, strides, pads, matmul_dtype)[0]


def _conv2d_mixed_fwd(x, kernel, strides, pads, matmul_dtype):
    dtype = jnp.dtype(matmul_dtype)
    kh, kw, _, cout = kernel.shape
    n = x.shape[0]
    out_hw = output_size(x.shape[1:3], (kh, kw), strides, pads)
    xc, kc = x.astype(dtype), kernel.astype(dtype)
    w = kc.reshape(-1, cout)

    def one_chunk(_, xi):  # xi: the bits of a chunk of images (matmul.as_bits)
        y = dot(from_bits(_patches(xi, (kh, kw), strides, pads, out_hw), dtype), w)
        return None, y.reshape(xi.shape[:1] + out_hw + (cout,))

    _, ys = lax.scan(one_chunk, None, _split(as_bits(xc), _image_chunks(n, out_hw, kernel.shape, dtype.itemsize)))
    return _merge(ys, n), (xc, kc, jnp.zeros((), x.dtype))


def _patches_t(x_cnhw, kernel_hw, strides, pads, out_hw):
    """[C, n, H, W] -> [kh * kw * C, n * out_h * out_w]: `_patches` transposed, built from a channel-first
    input so that its product with the output gradient is in the fast form."""
    xp = jnp.pad(x_cnhw, ((0, 0), (0, 0), pads[0], pads[1]))
    views = window_views(xp, kernel_hw, strides, out_hw, axes=(2, 3))
    return jnp.concatenate(views, axis=0).reshape(-1, x_cnhw.shape[1] * out_hw[0] * out_hw[1])


def _conv2d_mixed_bwd(strides, pads, matmul_dtype, residuals, g):
    xc, kc, x_like = residuals  # x_like only carries the input's dtype
    kh, kw, cin, cout = kc.shape
    n = xc.shape[0]
    out_hw = g.shape[1:3]
    w = kc.reshape(-1, cout)
    # dx = g convolved with the kernel flipped in space and transposed in channels (stride 1)
    flipped = jnp.transpose(kc[::-1, ::-1], (0, 1, 3, 2)).reshape(-1, cin)
    back = ((kh - 1 - pads[0][0], kh - 1 - pads[0][1]), (kw - 1 - pads[1][0], kw - 1 - pads[1][1]))
    patches_of = functools.partial(_patches, kernel_hw=(kh, kw), strides=strides, pads=pads, out_hw=out_hw)
    chunk = _image_chunks(n, out_hw, kc.shape, xc.dtype.itemsize)
    dtype = xc.dtype

    def one_chunk(dk, xg):  # the bits of a chunk of inputs and of output gradients (matmul.as_bits)
        xi, gi = xg
        rows = from_bits(gi.reshape(-1, cout), dtype)
        dk = dk + dot(from_bits(_patches_t(jnp.transpose(xi, (3, 0, 1, 2)), (kh, kw), strides, pads, out_hw), dtype),
                      rows)
        if strides == (1, 1):
            g_patches = from_bits(_patches(gi, (kh, kw), (1, 1), back, xi.shape[1:3]), dtype)
            dxi = dot(g_patches, flipped).reshape(xi.shape)
        else:  # the patches' gradient scattered back onto the input
            (dxi,) = jax.linear_transpose(patches_of, jax.ShapeDtypeStruct(xi.shape, jnp.float32))(
                dot(rows, w, 1, 1))
        return dk, dxi.astype(x_like.dtype)

    dk, dxs = lax.scan(one_chunk, jnp.zeros(w.shape, jnp.float32),
                       (_split(as_bits(xc), chunk), _split(as_bits(g.astype(dtype)), chunk)))
    return _merge(dxs, n), dk.reshape(kc.shape)


_conv2d_mixed.defvjp(_conv2d_mixed_fwd, _conv2d_mixed_bwd)
