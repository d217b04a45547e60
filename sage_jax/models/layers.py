"""Small layers shared by the models.

The 1-D convolutions of the UNet are written as shifted slices + one matmul
(im2col). On XLA's CPU backend a 1-D convolution whose length is shorter than its
kernel (the UNet's deepest level at horizon 16) is 60-200x slower than this form
(see shared/reference/xla_cpu.md); on GPU the form costs the same as a convolution.
Weights keep PyTorch's semantics (kernel [K, C_in, C_out], zero padding).

A kernel stored in bfloat16 (`sage_jax.models.precision.inference_weights`) makes its matmul run
in bfloat16 with float32 accumulation; activations, biases and everything else stay float32.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import flax.linen as nn


def mish(x):
    """Mish activation x * tanh(softplus(x)) (used throughout Diffusion Policy's UNet)."""
    return x * jnp.tanh(jax.nn.softplus(x))


def _matmul(x, kernel):
    """x @ kernel; a kernel of another dtype than x's (bfloat16) sets the product's (float32 accumulation and out)."""
    if kernel.dtype == x.dtype:
        return x @ kernel
    return jnp.matmul(x.astype(kernel.dtype), kernel, preferred_element_type=jnp.float32)


def _shifted_stack(x, kernel_size: int, pad_left: int, pad_right: int):
    """[B, T, C] -> [B, T + pad_left + pad_right - K + 1, K*C]: the K shifted views side by side."""
    xp = jnp.pad(x, ((0, 0), (pad_left, pad_right), (0, 0)))
    out_len = xp.shape[1] - kernel_size + 1
    return jnp.concatenate([xp[:, k:k + out_len] for k in range(kernel_size)], axis=-1)


class Conv1d(nn.Module):
    """1-D convolution over the time axis of [B, T, C], 'same' padding K//2, optional stride."""

    features: int
    kernel_size: int
    stride: int = 1
    padding: int | None = None

    @nn.compact
    def __call__(self, x):
        cin = x.shape[-1]
        k = self.kernel_size
        pad = k // 2 if self.padding is None else self.padding
        fan_in = cin * k
        bound = 1.0 / jnp.sqrt(fan_in)
        kernel = self.param("kernel", _uniform(bound), (k, cin, self.features))
        bias = self.param("bias", _uniform(bound), (self.features,))
        if k == 1 and self.stride == 1:
            return _matmul(x, kernel[0]) + bias
        cols = _shifted_stack(x, k, pad, pad)
        if self.stride > 1:
            cols = cols[:, ::self.stride]
        return _matmul(cols, kernel.reshape(k * cin, self.features)) + bias


class ConvTranspose1dX2(nn.Module):
    """PyTorch ``ConvTranspose1d(C, C, kernel_size=4, stride=2, padding=1)``: doubles T.

    With y[o] = sum_{i,k: o = 2i - 1 + k} x[i] W[k]:
    y[2j] = x[j] W1 + x[j-1] W3 and y[2j+1] = x[j+1] W0 + x[j] W2.
    """

    features: int

    @nn.compact
    def __call__(self, x):
        b, t, cin = x.shape
        bound = 1.0 / jnp.sqrt(cin * 4)
        kernel = self.param("kernel", _uniform(bound), (4, cin, self.features))
        bias = self.param("bias", _uniform(bound), (self.features,))
        zero = jnp.zeros_like(x[:, :1])
        x_prev = jnp.concatenate([zero, x[:, :-1]], axis=1)  # x[j-1]
        x_next = jnp.concatenate([x[:, 1:], zero], axis=1)  # x[j+1]
        even = _matmul(jnp.concatenate([x, x_prev], -1), jnp.concatenate([kernel[1], kernel[3]], 0))
        odd = _matmul(jnp.concatenate([x_next, x], -1), jnp.concatenate([kernel[0], kernel[2]], 0))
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
