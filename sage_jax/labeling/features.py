"""Frame features e_t for core-set selection: the vision encoder (+ proprioception) of a
model trained with the diffusion loss only (``config.model.use_state=False``).

Frames go through one jitted encoder call per fixed-size chunk (the last chunk is
edge-padded), so every episode length reuses the same compiled program.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from sage_jax.data.dataset import Dataset
from sage_jax.labeling.model_io import LoadedModel, check_crop
from sage_jax.models.sage import encode_frames
from sage_jax.training import images as image_ops


_ENCODERS: dict = {}


def make_frame_encoder(loaded: LoadedModel):
    """The jitted (params, images, proprio) -> features program, one per model spec and crop."""
    key = (loaded.spec, loaded.sampling.crop)
    if key not in _ENCODERS:
        _ENCODERS[key] = _build_encoder(loaded.model, loaded.sampling.crop)
    return _ENCODERS[key]


def _build_encoder(model, crop: int):

    @jax.jit
    def encode(params, images, proprio):  # {cam: uint8 [N, H, W, 3]}, [N, P] -> [N, F]
        imgs = {c: image_ops.center_crop(image_ops.to_float(v), crop)[None] for c, v in images.items()}
        return encode_frames(model, params, imgs, proprio[None])[0]

    return encode


def _chunks(length: int, chunk: int):
    for start in range(0, length, chunk):
        yield start, min(length, start + chunk)


def episode_frame_features(loaded: LoadedModel, dataset: Dataset, episodes: Sequence[int] | None = None, *,
                           chunk: int = 256, encoder=None) -> list[np.ndarray]:
    """Per-episode features [T_i, F] (float32) of ``episodes`` (default: all)."""
    episodes = range(len(dataset)) if episodes is None else episodes
    encode = encoder or make_frame_encoder(loaded)
    cams = loaded.spec.cameras
    check_crop(loaded, dataset)
    out = []
    for i in episodes:
        ep = dataset.load_episode(int(i))
        proprio = loaded.transform.proprio_in(ep.proprio)
        parts = []
        for a, b in _chunks(ep.length, chunk):
            idx = np.minimum(np.arange(a, a + chunk), b - 1)  # edge-pad the last chunk
            imgs = {c: jnp.asarray(np.asarray(ep.rgb[c])[idx]) for c in cams}
            parts.append(np.asarray(encode(loaded.params, imgs, jnp.asarray(proprio[idx])))[: b - a])
        out.append(np.concatenate(parts, 0).astype(np.float32))
    return out
