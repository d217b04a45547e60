"""Pose helpers for UR poses ``[x, y, z, rx, ry, rz]`` (metres, axis-angle in the base frame)."""

from __future__ import annotations

import math

import numpy as np


def rotvec_to_matrix(r) -> np.ndarray:
    r = np.asarray(r, dtype=float)
    theta = float(np.linalg.norm(r))
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * kx + (1.0 - math.cos(theta)) * (kx @ kx)


def matrix_to_rotvec(m) -> np.ndarray:
    m = np.asarray(m, dtype=float)
    cos = max(-1.0, min(1.0, (np.trace(m) - 1.0) / 2.0))
    theta = math.acos(cos)
    if theta < 1e-9:
        return np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / 2.0
    if math.pi - theta < 1e-6:
        # Near 180°: axis from the diagonal.
        axis = np.sqrt(np.maximum((np.diag(m) + 1.0) / 2.0, 0.0))
        i = int(np.argmax(axis))
        col = (m[:, i] + np.eye(3)[:, i]) / 2.0
        axis = col / np.linalg.norm(col)
        return axis * theta
    w = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / (2.0 * math.sin(theta))
    return w * theta


def pose_to_matrix(pose) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rotvec_to_matrix(pose[3:6])
    t[:3, 3] = pose[:3]
    return t


def matrix_to_pose(t) -> np.ndarray:
    return np.concatenate([np.asarray(t[:3, 3], dtype=float), matrix_to_rotvec(t[:3, :3])])


def pose_trans(p_from, p_from_to) -> np.ndarray:
    """URScript pose_trans: p_from ∘ p_from_to."""
    return matrix_to_pose(pose_to_matrix(p_from) @ pose_to_matrix(p_from_to))


def rotation_between(pose_a, pose_b) -> np.ndarray:
    """Rotation vector (base frame) taking pose_a's orientation to pose_b's."""
    return matrix_to_rotvec(rotvec_to_matrix(pose_b[3:6]) @ rotvec_to_matrix(pose_a[3:6]).T)


def interpolate(pose_a, pose_b, s: float) -> np.ndarray:
    """Linear position and slerp orientation, s in [0, 1]."""
    pa, pb = np.asarray(pose_a, dtype=float), np.asarray(pose_b, dtype=float)
    pos = pa[:3] + s * (pb[:3] - pa[:3])
    dr = rotation_between(pa, pb)
    rot = matrix_to_rotvec(rotvec_to_matrix(s * dr) @ rotvec_to_matrix(pa[3:6]))
    return np.concatenate([pos, rot])


def distance(pose_a, pose_b) -> tuple[float, float]:
    """(position distance m, rotation angle rad)."""
    pa, pb = np.asarray(pose_a, dtype=float), np.asarray(pose_b, dtype=float)
    return float(np.linalg.norm(pb[:3] - pa[:3])), float(np.linalg.norm(rotation_between(pa, pb)))


def step_toward(current, target, max_lin: float, max_rot: float) -> np.ndarray:
    """Move from current toward target by at most max_lin metres and max_rot radians; position and
    rotation are scaled together so the motion stays on the straight line / great circle."""
    d_lin, d_rot = distance(current, target)
    s = 1.0
    if d_lin > max_lin:
        s = min(s, max_lin / d_lin)
    if d_rot > max_rot:
        s = min(s, max_rot / d_rot)
    if s >= 1.0:
        return np.asarray(target, dtype=float).copy()
    return interpolate(current, target, s)


def tcp_velocity(prev_pose, pose, dt: float) -> np.ndarray:
    """Finite-difference TCP speed [vx, vy, vz, wx, wy, wz] in the base frame."""
    if dt <= 0:
        return np.zeros(6)
    return np.concatenate([(np.asarray(pose[:3]) - np.asarray(prev_pose[:3])) / dt, rotation_between(prev_pose, pose) / dt])


def is_finite_pose(pose) -> bool:
    a = np.asarray(pose, dtype=float)
    return a.shape == (6,) and bool(np.all(np.isfinite(a)))
