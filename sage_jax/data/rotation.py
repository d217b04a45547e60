"""Rotation conversions (NumPy, float64 inside): axis-angle <-> matrix <-> 6-D rotation.

The 6-D rotation (Zhou et al. 2019) is the first two columns of the rotation matrix,
flattened column by column; it is continuous, which the network prefers to axis-angle.
"""

from __future__ import annotations

import numpy as np


def axis_angle_to_matrix(rotvec) -> np.ndarray:
    """[..., 3] -> [..., 3, 3] (Rodrigues)."""
    v = np.asarray(rotvec, np.float64)
    theta = np.linalg.norm(v, axis=-1, keepdims=True)
    small = theta < 1e-12
    axis = v / np.where(small, 1.0, theta)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    k = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(v.shape[:-1] + (3, 3))
    th = theta[..., None]
    eye = np.broadcast_to(np.eye(3), k.shape)
    r = eye + np.sin(th) * k + (1.0 - np.cos(th)) * (k @ k)
    return np.where(small[..., None], eye, r)


def matrix_to_quaternion(r) -> np.ndarray:
    """[..., 3, 3] -> unit quaternion [..., 4] (w, x, y, z), w >= 0."""
    r = np.asarray(r, np.float64)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    candidates = np.stack([
        np.stack([1 + m00 + m11 + m22, r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1),
        np.stack([r[..., 2, 1] - r[..., 1, 2], 1 + m00 - m11 - m22, r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0]], -1),
        np.stack([r[..., 0, 2] - r[..., 2, 0], r[..., 0, 1] + r[..., 1, 0], 1 - m00 + m11 - m22, r[..., 1, 2] + r[..., 2, 1]], -1),
        np.stack([r[..., 1, 0] - r[..., 0, 1], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1], 1 - m00 - m11 + m22], -1),
    ], -2)  # [..., 4 candidates, 4]
    diag = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quaternion_to_axis_angle(q) -> np.ndarray:
    q = np.asarray(q, np.float64)
    q = np.where(q[..., :1] < 0, -q, q)
    w = np.clip(q[..., 0], -1.0, 1.0)
    xyz = q[..., 1:]
    s = np.linalg.norm(xyz, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s[..., 0], w)[..., None]
    return np.where(s > 1e-12, xyz / np.where(s > 1e-12, s, 1.0) * angle, 2.0 * xyz)


def matrix_to_axis_angle(r) -> np.ndarray:
    return quaternion_to_axis_angle(matrix_to_quaternion(r))


def matrix_to_rot6d(r) -> np.ndarray:
    """[..., 3, 3] -> [..., 6]: columns 0 and 1."""
    r = np.asarray(r)
    return np.concatenate([r[..., :, 0], r[..., :, 1]], axis=-1)


def rot6d_to_matrix(d6) -> np.ndarray:
    """[..., 6] -> [..., 3, 3] by Gram-Schmidt (tolerates non-orthonormal network outputs)."""
    d6 = np.asarray(d6, np.float64)
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / np.maximum(np.linalg.norm(a1, axis=-1, keepdims=True), 1e-9)
    a2 = a2 - np.sum(b1 * a2, -1, keepdims=True) * b1
    b2 = a2 / np.maximum(np.linalg.norm(a2, axis=-1, keepdims=True), 1e-9)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def axis_angle_to_rot6d(rotvec) -> np.ndarray:
    return matrix_to_rot6d(axis_angle_to_matrix(rotvec))


def rot6d_to_axis_angle(d6) -> np.ndarray:
    return matrix_to_axis_angle(rot6d_to_matrix(d6))
