"""Image preparation inside jitted code: one normalisation to [-1, 1], random crop in
training, centre crop at evaluation (never augmentation at evaluation)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def to_float(images_uint8):
    return images_uint8.astype(jnp.float32) / 127.5 - 1.0


def center_crop(images, crop: int):
    """[..., H, W, C] -> [..., crop, crop, C]; crop 0 keeps the image."""
    if crop <= 0:
        return images
    h, w = images.shape[-3], images.shape[-2]
    top, left = (h - crop) // 2, (w - crop) // 2
    return images[..., top:top + crop, left:left + crop, :]


def random_crop(rng, images, crop: int):
    """Per-sample random crop of [B, F, H, W, C]; the same crop for every frame of a sample."""
    if crop <= 0:
        return images
    b, f, h, w, c = images.shape
    ky, kx = jax.random.split(rng)
    tops = jax.random.randint(ky, (b,), 0, h - crop + 1)
    lefts = jax.random.randint(kx, (b,), 0, w - crop + 1)

    def one(img, top, left):
        return jax.lax.dynamic_slice(img, (0, top, left, 0), (f, crop, crop, c))

    return jax.vmap(one)(images, tops, lefts)
