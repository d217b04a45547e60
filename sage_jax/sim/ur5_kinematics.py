"""UR5 kinematics from its published DH parameters, in numpy only (no MuJoCo).

Shared by the simulated arm (`sage_jax.sim.robot`) and the emulated UR controller in
`sage_jax.runtime`. Frames follow Universal Robots' convention: the base frame is the
robot base, the TCP frame sits ``tcp_offset`` metres along the flange z axis, and a TCP
pose is ``[x, y, z, rx, ry, rz]`` (position in metres, axis-angle rotation vector).

Standard DH, one joint at a time: ``A_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``.
"""

from __future__ import annotations

import math

import numpy as np

# UR5 (CB3) published DH parameters.
D = np.array([0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823])
A = np.array([0.0, -0.425, -0.39225, 0.0, 0.0, 0.0])
ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])
_D, _A, _ALPHA = D.tolist(), A.tolist(), ALPHA.tolist()

#: Distance from the flange to the TCP (centre between the gripper fingertips).
TCP_OFFSET = 0.16
#: A comfortable elbow-up configuration with the tool pointing down.
HOME_Q = np.array([0.0, -1.9, 1.9, -1.571, -1.571, 0.0])
JOINT_LIMIT = 2 * np.pi


# --------------------------------------------------------------------------- rotations
def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def matrix_from_rotvec(rv) -> np.ndarray:
    """Rodrigues' formula: axis-angle vector -> 3x3 rotation matrix."""
    rv = np.asarray(rv, np.float64)
    theta = float(np.linalg.norm(rv))
    if theta < 1e-12:
        return np.eye(3) + skew(rv)
    k = skew(rv / theta)
    return np.eye(3) + np.sin(theta) * k + (1.0 - np.cos(theta)) * (k @ k)


def rotvec_from_matrix(R: np.ndarray, hemisphere: np.ndarray | None = None) -> np.ndarray:
    """3x3 rotation matrix -> axis-angle vector.

    With ``hemisphere`` (a unit vector), the result is chosen among the two equivalent
    vectors ``theta * n`` and ``(theta - 2 pi) * n`` so that it points into that half
    space. Tool-down poses have angles near pi, where the plain (angle <= pi) choice flips
    sign under a tiny tilt; `canonical_rotvec` uses the +x hemisphere to keep them
    continuous (angles may then exceed pi, which is still a valid UR rotation vector).
    """
    R = np.asarray(R, np.float64)
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos))
    if theta < 1e-9:
        rv = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    elif theta > np.pi - 1e-4:
        # axis from the symmetric part: R + I = 2 n n^T (+ O(pi - theta))
        M = (R + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(M)))
        n = M[:, i] / np.sqrt(max(M[i, i], 1e-12))
        s = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
        if np.dot(s, n) < 0:
            n = -n
        rv = theta * n / np.linalg.norm(n)
    else:
        n = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2.0 * np.sin(theta))
        rv = theta * n
    if hemisphere is not None:
        theta = float(np.linalg.norm(rv))
        if theta > 1e-9 and np.dot(rv, hemisphere) < 0:
            rv = rv / theta * (theta - 2.0 * np.pi)
    return rv


_PLUS_X = np.array([1.0, 0.0, 0.0])


def canonical_rotvec(R: np.ndarray) -> np.ndarray:
    """The rotation vector stored in datasets: the representative with ``rv . x >= 0``."""
    return rotvec_from_matrix(R, _PLUS_X)


def rotation_error(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rotation vector (base frame) that takes R to R_target, angle in [0, pi]."""
    return rotvec_from_matrix(R_target @ R.T)


# --------------------------------------------------------------------------- poses
def pose_to_matrix(pose6) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = matrix_from_rotvec(pose6[3:6])
    T[:3, 3] = pose6[:3]
    return T


def matrix_to_pose(T: np.ndarray) -> np.ndarray:
    return np.concatenate([T[:3, 3], canonical_rotvec(T[:3, :3])])


def dh_transform(q: float, d: float, a: float, alpha: float) -> np.ndarray:
    cq, sq, ca, sa = math.cos(q), math.sin(q), math.cos(alpha), math.sin(alpha)
    return np.array([[cq, -sq * ca, sq * sa, a * cq],
                     [sq, cq * ca, -cq * sa, a * sq],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def joint_frames(q, tcp_offset: float = TCP_OFFSET) -> list[np.ndarray]:
    """Frames 0..6 of the DH chain plus the TCP frame (8 4x4 matrices, base frame)."""
    frames = [np.eye(4)]
    T = np.eye(4)
    for i in range(6):
        T = T @ dh_transform(float(q[i]), _D[i], _A[i], _ALPHA[i])
        frames.append(T)
    tcp = T.copy()
    tcp[:3, 3] = T[:3, 3] + T[:3, 2] * tcp_offset
    frames.append(tcp)
    return frames


def forward(q, tcp_offset: float = TCP_OFFSET) -> np.ndarray:
    """TCP 4x4 transform in the base frame."""
    return joint_frames(q, tcp_offset)[-1]


def forward_pose(q, tcp_offset: float = TCP_OFFSET) -> np.ndarray:
    """TCP pose [x, y, z, rx, ry, rz] in the base frame."""
    return matrix_to_pose(forward(q, tcp_offset))


def _jacobian_from_frames(frames: list[np.ndarray]) -> np.ndarray:
    F = np.stack(frames[:6])
    z, o = F[:, :3, 2], F[:, :3, 3]
    J = np.empty((6, 6))
    J[:3] = np.cross(z, frames[-1][:3, 3] - o).T
    J[3:] = z.T
    return J


def jacobian(q, tcp_offset: float = TCP_OFFSET) -> np.ndarray:
    """Geometric Jacobian [6, 6] (linear rows first) of the TCP in the base frame."""
    return _jacobian_from_frames(joint_frames(q, tcp_offset))


def inverse(T_target: np.ndarray, q_init, tcp_offset: float = TCP_OFFSET, iters: int = 30,
            damping: float = 1e-4, tol: float = 1e-6) -> tuple[np.ndarray, bool]:
    """Damped least squares IK from ``q_init`` (stays on its branch). Returns (q, converged)."""
    q = np.array(q_init, np.float64)
    T_target = np.asarray(T_target, np.float64)
    err_norm = np.inf
    for _ in range(iters + 1):
        frames = joint_frames(q, tcp_offset)
        T = frames[-1]
        err = np.concatenate([T_target[:3, 3] - T[:3, 3], rotation_error(T_target[:3, :3], T[:3, :3])])
        err_norm = float(np.sqrt(err @ err))
        if err_norm < tol:
            return q, True
        if _ == iters:
            break
        J = _jacobian_from_frames(frames)
        dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
        step = float(np.max(np.abs(dq)))
        if step > 0.5:
            dq *= 0.5 / step
        q = q + dq
    return q, bool(err_norm < 1e-3)


def inverse_pose(pose6, q_init, tcp_offset: float = TCP_OFFSET, **kw) -> tuple[np.ndarray, bool]:
    return inverse(pose_to_matrix(pose6), q_init, tcp_offset, **kw)
