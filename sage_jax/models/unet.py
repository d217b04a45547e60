"""Diffusion Policy's ConditionalUnet1D (noise predictor ε_θ), structure intact.

Sinusoidal step embedding -> MLP; residual blocks Conv1d-GroupNorm(8)-Mish with FiLM
scale and bias from the condition between their two conv blocks; stride-2 Conv1d
down, ConvTranspose1d(4, 2, 1) up; channels-last [B, T, C] throughout.

The FiLM vectors depend on the denoising step and the condition only, not on x. At inference
`block_films` computes them for all the steps of a chunk at once, from the parameters, and the
UNet called with ``films=`` skips its step MLP and FiLM layers: the denoising loop then reads only
the convolution weights (the FiLM layers are 4 M parameters of dp_reference's 65 M, read once a chunk
instead of once a step).
"""

from __future__ import annotations

import math
from typing import Sequence

import jax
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
    def __call__(self, x, cond, film=None):
        """film: this block's precomputed FiLM vector [B, 2C] (`block_films`); then ``cond`` is unused."""
        block = lambda: Conv1dBlock(self.features, self.kernel_size, self.n_groups, self.matmul_dtype)  # noqa: E731
        h = block()(x)
        if film is None:
            film = nn.Dense(2 * self.features)(mish(cond))  # FiLM scale and bias, broadcast over T
        scale, bias = jnp.split(film[:, None, :], 2, axis=-1)
        h = scale * h + bias
        h = block()(h)
        residual = x if x.shape[-1] == self.features else Conv1d(self.features, 1, matmul_dtype=self.matmul_dtype)(x)
        return h + residual


class ConditionalUnet1D(nn.Module):
    """ε_θ(x_k, k, c): x [B, T, A], timesteps [B], global_cond [B, D] -> [B, T, A].

    With ``films`` (`block_films` of (timesteps, global_cond)) the step MLP and FiLM layers are skipped,
    and timesteps and global_cond are unused.
    """

    action_dim: int
    down_dims: Sequence[int] = (256, 512, 1024)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    matmul_dtype: str = "float32"  # the convolutions' matmuls (sage_jax.models.matmul)

    @nn.compact
    def __call__(self, x, timesteps, global_cond, films=None):
        if films is None:
            step = sinusoidal_embedding(timesteps, self.step_embed_dim)
            step = nn.Dense(4 * self.step_embed_dim)(step)
            step = nn.Dense(self.step_embed_dim)(mish(step))
            cond = jnp.concatenate([step, global_cond], axis=-1)
        else:
            cond = None
        md = self.matmul_dtype
        blocks = iter(films) if films is not None else None

        def block(f):
            module = ConditionalResidualBlock1D(f, self.kernel_size, self.n_groups, md)
            return lambda x, cond: module(x, cond, None if blocks is None else next(blocks))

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


def _dense(p, x):
    return x @ p["kernel"] + p["bias"]


def block_films(params, timesteps, global_cond, step_embed_dim: int):
    """Every residual block's FiLM vector, as `ConditionalUnet1D` computes them, from its parameters.

    params: the UNet's parameters; timesteps [N], global_cond [N, D] -> a tuple of [N, 2 C_i], one per
    ConditionalResidualBlock1D in the order the UNet uses them (the ``films`` argument of its call).
    """
    step = sinusoidal_embedding(timesteps, step_embed_dim)
    step = _dense(params["Dense_1"], mish(_dense(params["Dense_0"], step)))
    h = mish(jnp.concatenate([step, global_cond], axis=-1))
    names = sorted((k for k in params if k.startswith("ConditionalResidualBlock1D_")),
                   key=lambda k: int(k.rsplit("_", 1)[1]))
    return tuple(_dense(params[k]["Dense_0"], h) for k in names)


def films_per_step(params, timesteps, cond, step_embed_dim: int):
    """`block_films` for every (denoising step, batch row) pair: timesteps [S], cond [B, D] -> a tuple of
    [S, B, 2 C_i] (to scan over the steps)."""
    s, b = timesteps.shape[0], cond.shape[0]
    t = jnp.repeat(jnp.asarray(timesteps, jnp.int32), b)
    c = jnp.tile(cond, (s, 1))
    return jax.tree.map(lambda f: f.reshape(s, b, -1), block_films(params, t, c, step_embed_dim))
