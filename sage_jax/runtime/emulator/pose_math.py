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


# -- hot-path helpers in plain floats (numpy overhead dominates for 3-vectors) ---------------
def _quat(rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    theta = math.sqrt(rx * rx + ry * ry + rz * rz)
    if theta < 1e-12:
        return 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
    s = math.sin(0.5 * theta) / theta
    return math.cos(0.5 * theta), rx * s, ry * s, rz * s


def _qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _rotvec(q) -> tuple[float, float, float]:
    w, x, y, z = q
    if w < 0:  # shortest rotation
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        return 2.0 * x, 2.0 * y, 2.0 * z
    angle = 2.0 * math.atan2(n, w)
    return x / n * angle, y / n * angle, z / n * angle


def rotation_between(pose_a, pose_b) -> np.ndarray:
    """Rotation vector (base frame) taking pose_a's orientation to pose_b's."""
    qa = _quat(float(pose_a[3]), float(pose_a[4]), float(pose_a[5]))
    qb = _quat(float(pose_b[3]), float(pose_b[4]), float(pose_b[5]))
    return np.array(_rotvec(_qmul(qb, (qa[0], -qa[1], -qa[2], -qa[3]))))


def _distance(pa, pb) -> tuple[float, float, tuple, tuple]:
    qa = _quat(float(pa[3]), float(pa[4]), float(pa[5]))
    qb = _quat(float(pb[3]), float(pb[4]), float(pb[5]))
    dr = _rotvec(_qmul(qb, (qa[0], -qa[1], -qa[2], -qa[3])))
    dx, dy, dz = float(pb[0]) - float(pa[0]), float(pb[1]) - float(pa[1]), float(pb[2]) - float(pa[2])
    return math.sqrt(dx * dx + dy * dy + dz * dz), math.sqrt(dr[0] ** 2 + dr[1] ** 2 + dr[2] ** 2), dr, qa


def _interp(pa, pb, s: float, dr, qa) -> np.ndarray:
    q = _qmul(_quat(s * dr[0], s * dr[1], s * dr[2]), qa)
    r = _rotvec(q)
    # keep the rotation vector continuous with pose_a's representation
    return np.array([pa[0] + s * (pb[0] - pa[0]), pa[1] + s * (pb[1] - pa[1]), pa[2] + s * (pb[2] - pa[2]), *_near_rotvec(r, pa)])


def _near_rotvec(r, pose) -> tuple[float, float, float]:
    """The equivalent rotation vector (r or its 2π-complement) closest to pose's."""
    n = math.sqrt(r[0] ** 2 + r[1] ** 2 + r[2] ** 2)
    if n < 1e-9:
        return r
    alt_n = n - 2.0 * math.pi
    alt = (r[0] / n * alt_n, r[1] / n * alt_n, r[2] / n * alt_n)
    d0 = (r[0] - pose[3]) ** 2 + (r[1] - pose[4]) ** 2 + (r[2] - pose[5]) ** 2
    d1 = (alt[0] - pose[3]) ** 2 + (alt[1] - pose[4]) ** 2 + (alt[2] - pose[5]) ** 2
    return alt if d1 < d0 else r


def interpolate(pose_a, pose_b, s: float) -> np.ndarray:
    """Linear position and slerp orientation, s in [0, 1]."""
    _, _, dr, qa = _distance(pose_a, pose_b)
    return _interp(pose_a, pose_b, s, dr, qa)


def distance(pose_a, pose_b) -> tuple[float, float]:
    """(position distance m, rotation angle rad)."""
    d_lin, d_rot, _, _ = _distance(pose_a, pose_b)
    return d_lin, d_rot


def step_toward(current, target, max_lin: float, max_rot: float) -> np.ndarray:
    """Move from current toward target by at most max_lin metres and max_rot radians; position and
    rotation are scaled together so the motion stays on the straight line / great circle."""
    d_lin, d_rot, dr, qa = _distance(current, target)
    s = 1.0
    if d_lin > max_lin:
        s = min(s, max_lin / d_lin)
    if d_rot > max_rot:
        s = min(s, max_rot / d_rot)
    if s >= 1.0:
        return np.array(target, dtype=float)
    return _interp(current, target, s, dr, qa)


def tcp_velocity(prev_pose, pose, dt: float) -> np.ndarray:
    """Finite-difference TCP speed [vx, vy, vz, wx, wy, wz] in the base frame."""
    if dt <= 0:
        return np.zeros(6)
    _, _, dr, _ = _distance(prev_pose, pose)
    return np.array([(pose[0] - prev_pose[0]) / dt, (pose[1] - prev_pose[1]) / dt, (pose[2] - prev_pose[2]) / dt,
                     dr[0] / dt, dr[1] / dt, dr[2] / dt])


def is_finite_pose(pose) -> bool:
    a = np.asarray(pose, dtype=float)
    return a.shape == (6,) and bool(np.all(np.isfinite(a)))
