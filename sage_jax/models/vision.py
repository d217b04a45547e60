"""Vision encoder Enc_vision (DESIGN §4): ResNet-style conv net with GroupNorm and
spatial-softmax keypoints, one per camera, applied batched over every frame.

Images enter as float [N, H, W, 3] already normalised to [-1, 1] and cropped.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import flax.linen as nn


def _groups(channels: int) -> int:
    # Diffusion Policy replaces BatchNorm by GroupNorm with 16 channels per group.
    return max(1, channels // 16)


class BasicBlock(nn.Module):
    """ResNet basic block (two 3x3 convs) with GroupNorm."""

    features: int
    stride: int = 1

    @nn.compact
    def __call__(self, x):
        residual = x
        y = nn.Conv(self.features, (3, 3), (self.stride, self.stride), padding=1, use_bias=False)(x)
        y = nn.relu(nn.GroupNorm(num_groups=_groups(self.features))(y))
        y = nn.Conv(self.features, (3, 3), padding=1, use_bias=False)(y)
        y = nn.GroupNorm(num_groups=_groups(self.features))(y)
        if residual.shape != y.shape:
            residual = nn.Conv(self.features, (1, 1), (self.stride, self.stride), use_bias=False)(residual)
            residual = nn.GroupNorm(num_groups=_groups(self.features))(residual)
        return nn.relu(y + residual)


def spatial_softmax(features, temperature: float = 1.0):
    """Expected (x, y) image coordinates in [-1, 1] of each channel's softmax map.

    features [N, H, W, K] -> keypoints [N, K, 2].
    """
    n, h, w, k = features.shape
    logits = features.reshape(n, h * w, k) / temperature
    attention = jax.nn.softmax(logits, axis=1)
    ys, xs = jnp.meshgrid(jnp.linspace(-1.0, 1.0, h), jnp.linspace(-1.0, 1.0, w), indexing="ij")
    grid = jnp.stack([xs.reshape(-1), ys.reshape(-1)], axis=-1)  # [H*W, 2]
    return jnp.einsum("npk,pc->nkc", attention, grid)


class ResNetEncoder(nn.Module):
    """ResNet trunk -> 1x1 conv to ``num_keypoints`` maps -> spatial softmax -> Dense(feature_dim).

    ``widths``/``blocks`` set depth and width: ResNet18 is widths (64, 128, 256, 512), blocks (2, 2, 2, 2)
    with a 7x7 stride-2 stem and max-pool.
    """

    widths: Sequence[int] = (64, 128, 256, 512)
    blocks: Sequence[int] = (2, 2, 2, 2)
    stem_kernel: int = 7
    stem_stride: int = 2
    stem_pool: bool = True
    num_keypoints: int = 32
    feature_dim: int = 64

    @nn.compact
    def __call__(self, images):
        k = self.stem_kernel
        x = nn.Conv(self.widths[0], (k, k), (self.stem_stride, self.stem_stride), padding=k // 2, use_bias=False)(images)
        x = nn.relu(nn.GroupNorm(num_groups=_groups(self.widths[0]))(x))
        if self.stem_pool:
            x = nn.max_pool(x, (3, 3), (2, 2), padding=((1, 1), (1, 1)))
        for stage, (width, n_blocks) in enumerate(zip(self.widths, self.blocks)):
            for b in range(n_blocks):
                stride = 2 if (b == 0 and stage > 0) else 1
                x = BasicBlock(width, stride)(x)
        maps = nn.Conv(self.num_keypoints, (1, 1))(x)
        keypoints = spatial_softmax(maps).reshape(images.shape[0], -1)
        return nn.relu(nn.Dense(self.feature_dim)(keypoints))
