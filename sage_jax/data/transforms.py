"""Stored layout <-> model space, and the normalisers of a dataset.

Actions are converted chunk by chunk: in the ``relative`` action frame (sage_jax.data.action_frame) a
chunk's targets are expressed in the frame of the TCP pose observed with it, so every conversion of
actions takes that reference pose (stored layout); the ``absolute`` frame ignores it.

Stored proprio/action (DESIGN §3): xyz (3), axis-angle (3), gripper (1) = 7 values.
Model space with ``rotation="rot6d"``: xyz (3), 6-D rotation (6), gripper (1) = 10 values;
with ``rotation="none"`` the vector is used as stored (any dimension).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sage_jax.data import action_frame as frames
from sage_jax.data import rotation as rot
from sage_jax.data.normalizer import MinMaxNormalizer

ROTATIONS = ("rot6d", "none")


def check_rotation(rotation: str, dim: int, what: str) -> None:
    if rotation not in ROTATIONS:
        raise ValueError(f"data.rotation={rotation!r}: expected one of {ROTATIONS}")
    if rotation == "rot6d" and dim != 7:
        raise ValueError(f"data.rotation='rot6d' needs 7-D {what} (xyz, axis-angle, gripper); the dataset has {dim}. "
                         f"Use --config.data.rotation=none")


def to_model_space(x, rotation: str) -> np.ndarray:
    x = np.asarray(x, np.float32)
    if rotation == "none":
        return x
    return np.concatenate([x[..., :3], rot.axis_angle_to_rot6d(x[..., 3:6]).astype(np.float32), x[..., 6:7]], -1)


def from_model_space(y, rotation: str) -> np.ndarray:
    y = np.asarray(y, np.float32)
    if rotation == "none":
        return y
    return np.concatenate([y[..., :3], rot.rot6d_to_axis_angle(y[..., 3:9]).astype(np.float32), y[..., 9:10]], -1)


def model_dim(stored_dim: int, rotation: str) -> int:
    return stored_dim + 3 if rotation == "rot6d" else stored_dim


def identity_mask(dim: int, rotation: str) -> np.ndarray:
    mask = np.zeros(dim, bool)
    if rotation == "rot6d":
        mask[3:9] = True
    return mask


@dataclasses.dataclass(frozen=True)
class DataTransform:
    """Everything needed to move proprio/actions between stored layout and normalised model space."""

    rotation: str
    proprio: MinMaxNormalizer
    action: MinMaxNormalizer
    action_frame: str = "absolute"

    def proprio_in(self, x):
        return self.proprio.normalize(to_model_space(x, self.rotation))

    def _framed(self, x, reference, inverse: bool):
        if self.action_frame == "absolute":
            return x
        if reference is None:
            raise ValueError("a relative-frame action conversion needs the reference TCP pose (the chunk's proprio)")
        return (frames.to_absolute if inverse else frames.to_relative)(x, reference)

    def action_in(self, chunk, reference=None):
        """Stored absolute targets [..., H, A] -> normalised model space; ``reference`` [..., P] is the
        stored proprio the chunk was observed with (used by the relative frame)."""
        return self.action.normalize(to_model_space(self._framed(chunk, reference, False), self.rotation))

    def action_out(self, y, reference=None):
        """Normalised model space [..., H, D] -> stored absolute targets (inverse of ``action_in``)."""
        return self._framed(from_model_space(self.action.unnormalize(y), self.rotation), reference, True)

    def to_json(self) -> dict:
        return {"rotation": self.rotation, "proprio": self.proprio.to_json(), "action": self.action.to_json(),
                "action_frame": self.action_frame}

    @staticmethod
    def from_json(d) -> "DataTransform":
        return DataTransform(d["rotation"], MinMaxNormalizer.from_json(d["proprio"]), MinMaxNormalizer.from_json(d["action"]),
                             str(d.get("action_frame", "absolute")))

    @staticmethod
    def fit(dataset, episode_indices, rotation: str, action_frame: str = "absolute",
            chunk: tuple[int, int] | None = None) -> "DataTransform":
        """Fit the normalisers on ``episode_indices``; in the relative frame on every chunk the sampler can
        draw, ``chunk = (n_obs_steps, horizon)`` (required there)."""
        check_rotation(rotation, dataset.proprio_dim, "proprio")
        check_rotation(rotation, dataset.action_dim, "actions")
        frames.check_frame(action_frame, dataset.proprio_dim, dataset.action_dim)
        if action_frame == "relative" and chunk is None:
            raise ValueError("DataTransform.fit: the relative action frame needs chunk=(n_obs_steps, horizon)")
        props, acts = [], []
        for i in episode_indices:
            ep = dataset.load_episode(int(i))
            props.append(to_model_space(ep.proprio, rotation))
            action = np.asarray(ep.action)
            if action_frame == "relative":
                idx = frames.chunk_frames(np.arange(ep.length), chunk[0], chunk[1], ep.length)
                action = frames.to_relative(action[idx], np.asarray(ep.proprio)).reshape(-1, action.shape[-1])
            acts.append(to_model_space(action, rotation))
        p, a = np.concatenate(props), np.concatenate(acts)
        return DataTransform(rotation, MinMaxNormalizer.fit(p, identity_mask(p.shape[-1], rotation)),
                             MinMaxNormalizer.fit(a, identity_mask(a.shape[-1], rotation)), action_frame)
