"""Vision encoder Enc_vision (DESIGN §4): ResNet-style conv net with GroupNorm and
spatial-softmax keypoints, one per camera, applied batched over every frame.

Its 3x3 and stem convolutions are flax's ``nn.Conv`` with `conv2d.conv2d` in place of XLA's convolution
(the same parameters; a faster kernel gradient on CPU), and the stem's max-pool has its own gradient.

Images enter as float [N, H, W, 3] already normalised to [-1, 1] and cropped.
"""

from __future__ import annotations

import functools
from typing import Sequence

import jax
import jax.numpy as jnp
import flax.linen as nn
from jax.ad_checkpoint import checkpoint_name

from sage_jax.models.conv2d import conv2d, output_size, window_views
from sage_jax.models.remat import checkpoint_part


# The name of every convolution's output (jax.ad_checkpoint.checkpoint_name): with
# ``model.vision.remat`` the training step keeps only these for the backward pass and recomputes the
# GroupNorms, ReLUs and max-pool from them (`encoder_apply`, `sage_jax.models.remat`).
CONV_OUTPUT = "vision_conv_output"


def _groups(channels: int) -> int:
    # Diffusion Policy replaces BatchNorm by GroupNorm with 16 channels per group.
    return max(1, channels // 16)


class BasicBlock(nn.Module):
    """ResNet basic block (two 3x3 convs) with GroupNorm."""

    features: int
    stride: int = 1
    matmul_dtype: str = "float32"

    @nn.compact
    def __call__(self, x):
        residual = x
        conv = functools.partial(conv2d, matmul_dtype=self.matmul_dtype)
        y = nn.Conv(self.features, (3, 3), (self.stride, self.stride), padding=1, use_bias=False,
                    conv_general_dilated=conv)(x)
        y = nn.relu(nn.GroupNorm(num_groups=_groups(self.features))(checkpoint_name(y, CONV_OUTPUT)))
        y = nn.Conv(self.features, (3, 3), padding=1, use_bias=False, conv_general_dilated=conv)(y)
        y = nn.GroupNorm(num_groups=_groups(self.features))(checkpoint_name(y, CONV_OUTPUT))
        if residual.shape != y.shape:
            # padding 0 is 1x1's "SAME"; explicit, so that `conv2d` takes it (XLA's kernel gradient of this
            # strided 1x1 was 2x slower on 160 frames of 32 x 32 x 16). float32 under any matmul_dtype, as before.
            residual = nn.Conv(self.features, (1, 1), (self.stride, self.stride), padding=0, use_bias=False,
                               conv_general_dilated=conv2d)(residual)
            residual = nn.GroupNorm(num_groups=_groups(self.features))(checkpoint_name(residual, CONV_OUTPUT))
        return nn.relu(y + residual)


@functools.partial(jax.custom_vjp, nondiff_argnums=(1, 2, 3))
def max_pool(x, window: int = 3, stride: int = 2, pad: int = 1):
    """Max-pool of [N, H, W, C] over ``window`` x ``window`` patches with ``pad`` of -inf on each side
    (the ResNet stem's pool, PyTorch's ``MaxPool2d(3, 2, 1)``).

    The forward pass is XLA's windowed max; the gradient is written by hand. XLA's CPU backend
    differentiates a windowed max through int32 index tensors and a scatter: for the stem's pool of
    dp_reference at batch 64 (128 frames of 42 x 42 x 64), the vision encoder's forward + backward took
    3.05 s with 657 MB of temporaries that way and takes 2.68 s with 602 MB this way. The gradient is the
    same: each output's gradient goes to the first input in the window (row-major) that equals the maximum.
    """
    return nn.max_pool(x, (window, window), (stride, stride), padding=((pad, pad), (pad, pad)))


def _max_pool_fwd(x, window, stride, pad):
    out = max_pool(x, window, stride, pad)
    return out, (x, out)


def _max_pool_bwd(window, stride, pad, residuals, g):
    x, out = residuals
    hw, strides, pads = (window, window), (stride, stride), ((pad, pad), (pad, pad))
    out_hw = output_size(x.shape[1:3], hw, strides, pads)
    xp = jnp.pad(x, ((0, 0), *pads, (0, 0)), constant_values=-jnp.inf)
    taken = jnp.zeros(out.shape, bool)
    parts = []
    for view in window_views(xp, hw, strides, out_hw):
        first = (view == out) & ~taken
        taken = taken | first
        parts.append(jnp.where(first, g, 0.0).astype(g.dtype))
    pad_views = lambda z: window_views(jnp.pad(z, ((0, 0), *pads, (0, 0))), hw, strides, out_hw)  # noqa: E731
    _, scatter_back = jax.vjp(pad_views, x)
    return scatter_back(parts)


max_pool.defvjp(_max_pool_fwd, _max_pool_bwd)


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


def grid_features(maps):
    """A feature map [N, H, W, C] flattened to [N, H * W * C]: each channel's response at each position."""
    return maps.reshape(maps.shape[0], -1)


class ResNetEncoder(nn.Module):
    """ResNet trunk -> 1x1 conv to ``num_keypoints`` maps -> spatial softmax -> Dense(feature_dim).

    With ``grid_channels`` > 0 the Dense layer also reads the trunk's last feature map itself, through a
    1x1 conv to that many channels, flattened over the map's positions (`grid_features`): what is where,
    beside the keypoints' where. A keypoint is the softmax-weighted mean position of its map, so it does
    not say how strongly the map responds, and a map that responds to two objects points between them.

    ``widths``/``blocks`` set depth and width: ResNet18 is widths (64, 128, 256, 512), blocks (2, 2, 2, 2)
    with a 7x7 stride-2 stem and max-pool. The parts (``stem``, ``BasicBlock_<i>``, ``head``) are also
    applied one by one by `encoder_apply`, which can recompute each part's activations in the backward pass.
    """

    widths: Sequence[int] = (64, 128, 256, 512)
    blocks: Sequence[int] = (2, 2, 2, 2)
    stem_kernel: int = 7
    stem_stride: int = 2
    stem_pool: bool = True
    num_keypoints: int = 32
    feature_dim: int = 64
    grid_channels: int = 0
    # the 3x3 convolutions' matmuls (sage_jax.models.matmul). The stem keeps float32: with 3 input
    # channels its patches are narrow and as bfloat16 matmuls it was slower here (159 vs 65 ms forward).
    matmul_dtype: str = "float32"

    @property
    def num_blocks(self) -> int:
        return sum(self.blocks)

    def setup(self):
        # attribute names = the parameter names of the earlier compact definition (checkpoints load as before)
        k = self.stem_kernel
        self.Conv_0 = nn.Conv(self.widths[0], (k, k), (self.stem_stride, self.stem_stride), padding=k // 2,
                              use_bias=False, conv_general_dilated=conv2d)
        self.GroupNorm_0 = nn.GroupNorm(num_groups=_groups(self.widths[0]))
        i = 0
        for stage, (width, n_blocks) in enumerate(zip(self.widths, self.blocks)):
            for b in range(n_blocks):
                stride = 2 if (b == 0 and stage > 0) else 1
                setattr(self, f"BasicBlock_{i}", BasicBlock(width, stride, self.matmul_dtype))
                i += 1
        self.Conv_1 = nn.Conv(self.num_keypoints, (1, 1))
        if self.grid_channels:
            self.GridConv = nn.Conv(self.grid_channels, (1, 1))
        self.Dense_0 = nn.Dense(self.feature_dim)

    @property
    def head_params(self) -> tuple[str, ...]:
        """The parameter names of `head`."""
        return ("Conv_1", "Dense_0") + (("GridConv",) if self.grid_channels else ())

    def stem(self, images):
        x = self.Conv_0(images)
        x = nn.relu(self.GroupNorm_0(checkpoint_name(x, CONV_OUTPUT)))
        return max_pool(x, 3, 2, 1) if self.stem_pool else x

    def block(self, x, i: int):
        return getattr(self, f"BasicBlock_{i}")(x)

    def head(self, x):
        features = spatial_softmax(self.Conv_1(x)).reshape(x.shape[0], -1)
        if self.grid_channels:
            features = jnp.concatenate([features, grid_features(self.GridConv(x))], axis=-1)
        return nn.relu(self.Dense_0(features))

    def __call__(self, images):
        x = self.stem(images)
        for i in range(self.num_blocks):
            x = self.block(x, i)
        return self.head(x)


def encoder_apply(encoder: ResNetEncoder, params, images, remat: bool = False):
    """``encoder.apply({"params": params}, images)`` as a pure function of the parameters, part by part.

    With ``remat`` the stem and each residual block keep only their convolutions' outputs (and their
    input) for the backward pass and recompute their GroupNorms, ReLUs and max-pool from them when the
    backward pass reaches them (`sage_jax.models.remat.recompute_after_cotangent`). At dp_reference's
    batch 64 that is most of the training step's activation memory (DESIGN §8, launch/bench_core.py).
    """
    def part(keys, method):
        def fn(p, x):
            return encoder.apply({"params": p}, x, method=method)
        fn = checkpoint_part(fn, CONV_OUTPUT) if remat else fn
        return lambda x: fn({k: params[k] for k in keys}, x)

    x = part(("Conv_0", "GroupNorm_0"), ResNetEncoder.stem)(images)
    for i in range(encoder.num_blocks):
        x = part((f"BasicBlock_{i}",), functools.partial(ResNetEncoder.block, i=i))(x)
    return part(encoder.head_params, ResNetEncoder.head)(x)
