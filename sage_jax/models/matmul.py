"""Training matmuls in bfloat16 with float32 accumulation (``model.matmul_dtype="bfloat16"``).

This machine's CPU (AMX / AVX512-BF16) multiplies bfloat16 matrices into float32 about three times as
fast as float32 ones through XLA's YNNPACK path (a 1024^3 product: 3.5 ms vs 11-14 ms here). XLA takes
that path only for a product of two bfloat16 operands asked for in float32 whose left operand is
contracted over its last axis and whose operands are row-major; anything else is converted to float32
and runs on XLA's own kernels, slower than plain float32. The functions here keep every product of
training, forward and backward, in that form:

- forward   y = cols(x) W                      cols [M, K], W [K, N]
- input     dcols = bf16(g) bf16(W)^T            then scattered back onto x (in float32)
- weights   dW = colsT(x) bf16(g)                 colsT [K, M] is built from a channel-first copy of x:
            the transpose autodiff would take (cols^T, contracted over its first axis) is one of the
            forms XLA sends to its slow kernels (80-130 GFLOP/s instead of 250-590 at the UNet's sizes)

where cols(x) stacks shifted (1-D) or windowed (2-D, `sage_jax.models.conv2d`) views of the input side
by side. The input is kept for the backward pass in bfloat16, which halves that activation memory.

XLA's CPU backend also has no bfloat16 data movement: it pads, slices, concatenates and transposes
bfloat16 arrays by converting them to float32 and back. The views are therefore built on the bits
(`as_bits`: the same 16 bits as uint16, moved natively) and read back as bfloat16 for the product; a
[128, 21, 21, 64] input's 3 x 3 patches take 97 ms as bfloat16 and 39 ms as uint16 here.

Parameters, the optimizer, GroupNorm, activations and the losses stay float32: the usual mixed-precision
recipe (float32 master weights, bfloat16 matmul operands), the precision a TPU's default matmul uses.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import lax


def as_bits(x):
    """A bfloat16 array's bits as uint16 (for data movement; see the module docstring)."""
    return lax.bitcast_convert_type(x, jnp.uint16)


def from_bits(bits, dtype):
    return lax.bitcast_convert_type(bits, dtype)


def dot(a, b, contract_a: int = 1, contract_b: int = 0):
    """2-D product, accumulated and returned in float32."""
    return lax.dot_general(a, b, (((contract_a,), (contract_b,)), ((), ())), preferred_element_type=jnp.float32)


def shifted_views(x, offsets, stride: int, out_len: int, time_axis: int = 1):
    """Views of x along ``time_axis`` at out[t] = x[stride * t + offset] (zero outside), one per offset,
    concatenated on the last axis (time_axis=1, x [B, T, C] -> [B, out_len, n_offsets * C]) or on the
    first (time_axis=2, x [C, B, T] -> [n_offsets * C, B, out_len])."""
    t = x.shape[time_axis]
    lo = max(0, -min(offsets))
    hi = max(0, stride * (out_len - 1) + max(offsets) + 1 - t)
    pads = [(0, 0)] * x.ndim
    pads[time_axis] = (lo, hi)
    xp = jnp.pad(x, pads)
    views = [lax.slice_in_dim(xp, lo + o, lo + o + stride * (out_len - 1) + 1, stride, axis=time_axis)
             for o in offsets]
    return jnp.concatenate(views, axis=-1 if time_axis == 1 else 0)


def tap_matmul(x, w, offsets, stride: int = 1, out_len: int | None = None, matmul_dtype: str = "float32"):
    """y[b, t] = sum_k x[b, stride * t + offsets[k]] @ w[k]: x [B, T, C], w [len(offsets) * C, N] ->
    [B, out_len, N] float32. A 1-D convolution (offsets -pad .. K-1-pad) or one half of a transposed
    one; in ``matmul_dtype`` as the module docstring says."""
    offsets = tuple(int(o) for o in offsets)
    out_len = x.shape[1] if out_len is None else int(out_len)
    if matmul_dtype == "float32":
        cols = shifted_views(x, offsets, stride, out_len) if offsets != (0,) or stride != 1 else x
        return cols @ w
    return _tap_matmul(x, w, offsets, int(stride), out_len, matmul_dtype)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3, 4, 5))
def _tap_matmul(x, w, offsets, stride, out_len, matmul_dtype):
    return _tap_matmul_fwd(x, w, offsets, stride, out_len, matmul_dtype)[0]


def _tap_matmul_fwd(x, w, offsets, stride, out_len, matmul_dtype):
    dtype = jnp.dtype(matmul_dtype)
    xc, wc = x.astype(dtype), w.astype(dtype)
    b = x.shape[0]
    cols = from_bits(shifted_views(as_bits(xc), offsets, stride, out_len), dtype).reshape(b * out_len, -1)
    y = dot(cols, wc).reshape(b, out_len, w.shape[-1])
    return y, (xc, wc, jnp.zeros((), x.dtype))


def _tap_matmul_bwd(offsets, stride, out_len, matmul_dtype, residuals, g):
    xc, wc, x_like = residuals  # x_like only carries the input's dtype
    b, t, c = xc.shape
    gc = g.reshape(-1, g.shape[-1]).astype(xc.dtype)
    cols_t = shifted_views(jnp.transpose(as_bits(xc), (2, 0, 1)), offsets, stride, out_len, time_axis=2)
    dw = dot(from_bits(cols_t.reshape(cols_t.shape[0], -1), xc.dtype), gc)
    cols_of = lambda z: shifted_views(z, offsets, stride, out_len)  # noqa: E731
    (dx,) = jax.linear_transpose(cols_of, jax.ShapeDtypeStruct((b, t, c), jnp.float32))(
        dot(gc, wc, 1, 1).reshape(b, out_len, -1))
    return dx.astype(x_like.dtype), dw


_tap_matmul.defvjp(_tap_matmul_fwd, _tap_matmul_bwd)
