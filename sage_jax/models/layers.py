"""Small layers shared by the models.

The 1-D convolutions of the UNet are written as shifted slices + one matmul
(im2col). On XLA's CPU backend a 1-D convolution whose length is shorter than its
kernel (the UNet's deepest level at horizon 16) is 60-200x slower than this form
(see shared/reference/xla_cpu.md); on GPU the form costs the same as a convolution.
Weights keep PyTorch's semantics (kernel [K, C_in, C_out], zero padding).

At inference the kernels may come in bfloat16 or int8, output channels first (``kernel_t``, ``even_t``,
``odd_t``: `sage_jax.models.precision.inference_weights`; int8 kernels come with a float32 scale per
output channel, ``<name>_scale``). Their matmuls then run in bfloat16 with float32 accumulation, or in
int8 with int32 accumulation on activations quantized row by row; activations, biases and everything
else stay float32.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import flax.linen as nn

from sage_jax.models.matmul import shifted_views, tap_matmul


def mish(x):
    """Mish activation x * tanh(softplus(x)) (used throughout Diffusion Policy's UNet)."""
    return x * jnp.tanh(jax.nn.softplus(x))


def quantize_rows(rows):
    """Symmetric int8 quantization of each row of [M, K] float32: (q int8 [M, K], scale [M, 1]),
    rows ≈ q * scale (round to nearest, |q| <= 127; an all-zero row gets scale 1)."""
    amax = jnp.max(jnp.abs(rows), axis=-1, keepdims=True)
    scale = jnp.where(amax > 0, amax / 127.0, 1.0)
    return jnp.clip(jnp.round(rows / scale), -127, 127).astype(jnp.int8), scale


def _matmul_t(x, kernel_t, scale=None):
    """x @ kernel_t.T for an inference kernel [C_out, C_in], returned in float32: bfloat16 operands with
    float32 accumulation, or, for an int8 kernel with its per-output-channel ``scale`` [C_out], int8
    operands (x quantized per row, `quantize_rows`) with int32 accumulation, rescaled."""
    rows = x.reshape(-1, x.shape[-1])  # 2-D, so XLA keeps the kernel's layout
    dims = (((1,), (1,)), ((), ()))
    if kernel_t.dtype == jnp.int8:
        q, row_scale = quantize_rows(rows)
        acc = jax.lax.dot_general(q, kernel_t, dims, preferred_element_type=jnp.int32)
        out = acc.astype(jnp.float32) * row_scale * scale
    else:
        out = jax.lax.dot_general(rows.astype(kernel_t.dtype), kernel_t, dims, preferred_element_type=jnp.float32)
    return out.reshape(x.shape[:-1] + (kernel_t.shape[0],))


def _inference_kernel(module: nn.Module, name: str):
    """An inference-layout kernel and its int8 scale (None for bfloat16 kernels)."""
    scale = module.get_variable("params", name + "_scale") if module.has_variable("params", name + "_scale") else None
    return module.get_variable("params", name), scale


class Conv1d(nn.Module):
    """1-D convolution over the time axis of [B, T, C], 'same' padding K//2, optional stride."""

    features: int
    kernel_size: int
    stride: int = 1
    padding: int | None = None
    matmul_dtype: str = "float32"  # training matmuls (sage_jax.models.matmul)

    @nn.compact
    def __call__(self, x):
        cin = x.shape[-1]
        k = self.kernel_size
        pad = k // 2 if self.padding is None else self.padding
        fan_in = cin * k
        bound = 1.0 / jnp.sqrt(fan_in)
        inference = self.has_variable("params", "kernel_t")
        if inference:
            kernel_t, scale = _inference_kernel(self, "kernel_t")
        else:
            kernel = self.param("kernel", _uniform(bound), (k, cin, self.features))
        bias = self.param("bias", _uniform(bound), (self.features,))
        offsets = tuple(range(-pad, k - pad))
        out_len = (x.shape[1] + 2 * pad - k) // self.stride + 1
        if inference:
            cols = shifted_views(x, offsets, self.stride, out_len) if k > 1 or self.stride > 1 else x
            return _matmul_t(cols, kernel_t, scale) + bias
        return tap_matmul(x, kernel.reshape(k * cin, self.features), offsets, self.stride, out_len,
                          self.matmul_dtype) + bias


def conv_transpose_halves(kernel):
    """ConvTranspose1dX2's kernel [4, C_in, C_out] as the [2 * C_in, C_out] kernels of its even and odd
    outputs: even = [x, x_prev] @ [W1; W3], odd = [x_next, x] @ [W0; W2]."""
    return jnp.concatenate([kernel[1], kernel[3]], 0), jnp.concatenate([kernel[0], kernel[2]], 0)


class ConvTranspose1dX2(nn.Module):
    """PyTorch ``ConvTranspose1d(C, C, kernel_size=4, stride=2, padding=1)``: doubles T.

    With y[o] = sum_{i,k: o = 2i - 1 + k} x[i] W[k]:
    y[2j] = x[j] W1 + x[j-1] W3 and y[2j+1] = x[j+1] W0 + x[j] W2.
    """

    features: int
    matmul_dtype: str = "float32"

    @nn.compact
    def __call__(self, x):
        b, t, cin = x.shape
        bound = 1.0 / jnp.sqrt(cin * 4)
        inference = self.has_variable("params", "even_t")
        if not inference:
            kernel = self.param("kernel", _uniform(bound), (4, cin, self.features))
        bias = self.param("bias", _uniform(bound), (self.features,))
        even_taps, odd_taps = (0, -1), (1, 0)  # [x[j], x[j-1]] and [x[j+1], x[j]]
        if inference:  # the halves made once at load (precision.inference_weights)
            even = _matmul_t(shifted_views(x, even_taps, 1, t), *_inference_kernel(self, "even_t"))
            odd = _matmul_t(shifted_views(x, odd_taps, 1, t), *_inference_kernel(self, "odd_t"))
        else:
            w_even, w_odd = conv_transpose_halves(kernel)
            even = tap_matmul(x, w_even, even_taps, matmul_dtype=self.matmul_dtype)
            odd = tap_matmul(x, w_odd, odd_taps, matmul_dtype=self.matmul_dtype)
        y = jnp.stack([even, odd], axis=2).reshape(b, 2 * t, self.features)
        return y + bias


def _uniform(bound):
    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)
    return init


class MLP(nn.Module):
    """Dense layers with Mish between them (none after the last)."""

    features: tuple[int, ...]

    @nn.compact
    def __call__(self, x):
        for i, f in enumerate(self.features):
            x = nn.Dense(f)(x)
            if i < len(self.features) - 1:
                x = mish(x)
        return x
