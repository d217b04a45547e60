"""Action frames: absolute TCP targets (Diffusion Policy) or targets relative to the current TCP pose (UMI).

``data.action_frame``:
  * ``absolute``: the network predicts the stored targets, base frame (DESIGN §3).
  * ``relative``: each target pose of a chunk is expressed in the frame of the TCP pose measured at the
    chunk's observation (the last of the n_obs_steps frames): p' = Rᵀ(p − p_ref), R' = Rᵀ R_target.
    The gripper width stays absolute. With a wrist camera only, this is what the camera sees: the next
    button's offset from the tool, the same wherever and at whatever yaw the arm stands, where an absolute
    target asks the network to add the arm's position to what it sees (UMI, Chi et al. 2024, §4.2
    "relative trajectory").

The dataset always stores absolute targets; the conversion lives here and nowhere else, applied by
``DataTransform`` in training and undone by ``Policy`` at inference, so evaluation, the robot runtime
and recorded episodes only ever see absolute targets.
"""

from __future__ import annotations

import numpy as np

from sage_jax.data import rotation as rot

FRAMES = ("absolute", "relative")


def check_frame(frame: str, proprio_dim: int, action_dim: int) -> None:
    if frame not in FRAMES:
        raise ValueError(f"data.action_frame={frame!r}: expected one of {FRAMES}")
    if frame == "relative" and (proprio_dim != 7 or action_dim != 7):
        raise ValueError(f"data.action_frame='relative' needs 7-D proprio and actions (xyz, axis-angle, gripper); "
                         f"the dataset has proprio {proprio_dim}, actions {action_dim}. Use data.action_frame=absolute")


def to_relative(action, reference) -> np.ndarray:
    """Absolute targets [..., H, 7] -> targets in the frame of ``reference`` [..., 7] (a TCP pose)."""
    a, ref = np.asarray(action, np.float64), np.asarray(reference, np.float64)[..., None, :]
    r_ref = rot.axis_angle_to_matrix(ref[..., 3:6])  # [..., 1, 3, 3]
    r_ref_t = np.swapaxes(r_ref, -1, -2)
    pos = np.einsum("...ij,...j->...i", r_ref_t, a[..., :3] - ref[..., :3])
    r = r_ref_t @ rot.axis_angle_to_matrix(a[..., 3:6])
    return np.concatenate([pos, rot.matrix_to_axis_angle(r), a[..., 6:]], -1).astype(np.float32)


def to_absolute(action, reference) -> np.ndarray:
    """Inverse of ``to_relative``: targets [..., H, 7] in the frame of ``reference`` [..., 7] -> base frame."""
    a, ref = np.asarray(action, np.float64), np.asarray(reference, np.float64)[..., None, :]
    r_ref = rot.axis_angle_to_matrix(ref[..., 3:6])
    pos = ref[..., :3] + np.einsum("...ij,...j->...i", r_ref, a[..., :3])
    r = r_ref @ rot.axis_angle_to_matrix(a[..., 3:6])
    return np.concatenate([pos, rot.matrix_to_axis_angle(r), a[..., 6:]], -1).astype(np.float32)


def chunk_frames(t, n_obs_steps: int, horizon: int, length: int) -> np.ndarray:
    """Frame indices of the action chunk observed at frame(s) ``t`` (edge-clipped): t−n_obs+1 .. t−n_obs+horizon."""
    t = np.asarray(t)
    return np.clip(t[..., None] - n_obs_steps + 1 + np.arange(horizon), 0, length - 1)
