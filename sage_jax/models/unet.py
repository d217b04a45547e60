"""Diffusion Policy's ConditionalUnet1D (noise predictor ε_θ), structure intact.

Sinusoidal step embedding -> MLP; residual blocks Conv1d-GroupNorm(8)-Mish with FiLM
scale and bias from the condition between their two conv blocks; stride-2 Conv1d
down, ConvTranspose1d(4, 2, 1) up; channels-last [B, T, C] throughout.
"""

from __future__ import annotations

import math
from typing import Sequence

import jax.numpy as jnp
import flax.linen as nn

from sage_jax.models.layers import Conv1d, ConvTranspose1dX2, mish


def sinusoidal_embedding(timesteps, dim: int):
    """[B] -> [B, dim]: concat(sin(t f_k), cos(t f_k)), f_k = exp(-k ln(10000) / (dim/2 - 1))."""
    half = dim // 2
    freqs = jnp.exp(-math.log(10000.0) * jnp.arange(half) / (half - 1))
    args = timesteps.astype(jnp.float32)[:, None] * freqs[None, :]
    return jnp.concatenate([jnp.sin(args), jnp.cos(args)], axis=-1)


class Conv1dBlock(nn.Module):
    features: int
    kernel_size: int
    n_groups: int = 8
    matmul_dtype: str = "float32"

    @nn.compact
    def __call__(self, x):
        x = Conv1d(self.features, self.kernel_size, matmul_dtype=self.matmul_dtype)(x)
        return mish(nn.GroupNorm(num_groups=self.n_groups)(x))


class ConditionalResidualBlock1D(nn.Module):
    features: int
    kernel_size: int
    n_groups: int = 8
    matmul_dtype: str = "float32"

    @nn.compact
    def __call__(self, x, cond):
        block = lambda: Conv1dBlock(self.features, self.kernel_size, self.n_groups, self.matmul_dtype)  # noqa: E731
        h = block()(x)
        film = nn.Dense(2 * self.features)(mish(cond))  # FiLM scale and bias, broadcast over T
        scale, bias = jnp.split(film[:, None, :], 2, axis=-1)
        h = scale * h + bias
        h = block()(h)
        residual = x if x.shape[-1] == self.features else Conv1d(self.features, 1, matmul_dtype=self.matmul_dtype)(x)
        return h + residual


class ConditionalUnet1D(nn.Module):
    """ε_θ(x_k, k, c): x [B, T, A], timesteps [B], global_cond [B, D] -> [B, T, A]."""

    action_dim: int
    down_dims: Sequence[int] = (256, 512, 1024)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    matmul_dtype: str = "float32"  # the convolutions' matmuls (sage_jax.models.matmul)

    @nn.compact
    def __call__(self, x, timesteps, global_cond):
        step = sinusoidal_embedding(timesteps, self.step_embed_dim)
        step = nn.Dense(4 * self.step_embed_dim)(step)
        step = nn.Dense(self.step_embed_dim)(mish(step))
        cond = jnp.concatenate([step, global_cond], axis=-1)
        md = self.matmul_dtype
        block = lambda f: ConditionalResidualBlock1D(f, self.kernel_size, self.n_groups, md)  # noqa: E731

        skips = []
        n_levels = len(self.down_dims)
        for level, dim in enumerate(self.down_dims):
            x = block(dim)(x, cond)
            x = block(dim)(x, cond)
            skips.append(x)
            if level < n_levels - 1:
                x = Conv1d(dim, 3, stride=2, padding=1, matmul_dtype=md)(x)
        for _ in range(2):
            x = block(self.down_dims[-1])(x, cond)
        for level in reversed(range(n_levels - 1)):
            dim_in = self.down_dims[level]
            x = jnp.concatenate([x, skips[level + 1]], axis=-1)
            x = block(dim_in)(x, cond)
            x = block(dim_in)(x, cond)
            x = ConvTranspose1dX2(dim_in, md)(x)
        x = Conv1dBlock(self.down_dims[0], self.kernel_size, self.n_groups, md)(x)
        return Conv1d(self.action_dim, 1, matmul_dtype=md)(x)
