"""UR5 kinematics for the emulated arm.

Prefers ``sage_jax.sim.ur5_kinematics`` (the simulator's numpy FK/IK) when it exists and offers
recognisable functions; otherwise uses the small built-in model below: standard DH forward
kinematics with the public UR5 parameters and a damped-least-squares IK that stays near the
current joints (the nearest-solution rule of the controller's ``get_inverse_kin``).
"""

from __future__ import annotations

import importlib
import logging
import math
from typing import Callable

import numpy as np

from sage_jax.runtime.emulator import pose_math

log = logging.getLogger(__name__)

# UR5 DH parameters (Universal Robots, "DH parameters for calculations of kinematics and dynamics").
UR5_D = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
UR5_A = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
UR5_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)

# Iterations per call of the simulator's iterative IK (when it takes ``iters``).
IK_ITERATIONS = 2

# A comfortable, non-singular start configuration (elbow up, tool pointing down).
HOME_Q = np.array([0.0, -1.9, 1.9, -1.57, -1.57, 0.0])


def _frames(q) -> list[np.ndarray]:
    """Base-frame transforms of the DH frames 0..6."""
    t = np.eye(4)
    out = [t]
    for qi, d, a, al in zip(q, UR5_D, UR5_A, UR5_ALPHA):
        ct, st, ca, sa = math.cos(qi), math.sin(qi), math.cos(al), math.sin(al)
        t = t @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]])
        out.append(t)
    return out


def builtin_fk(q) -> np.ndarray:
    return pose_math.matrix_to_pose(_frames(q)[-1])


def geometric_jacobian(q) -> tuple[np.ndarray, np.ndarray]:
    """(6x6 base-frame geometric Jacobian, tool transform)."""
    frames = _frames(q)
    pe = frames[-1][:3, 3]
    jac = np.empty((6, 6))
    for j in range(6):
        z, p = frames[j][:3, 2], frames[j][:3, 3]
        r0, r1, r2 = pe[0] - p[0], pe[1] - p[1], pe[2] - p[2]
        jac[0, j] = z[1] * r2 - z[2] * r1
        jac[1, j] = z[2] * r0 - z[0] * r2
        jac[2, j] = z[0] * r1 - z[1] * r0
        jac[3:, j] = z
    return jac, frames[-1]


def _pose_error(pose_now, pose_goal) -> np.ndarray:
    return np.concatenate([np.asarray(pose_goal[:3]) - pose_now[:3], pose_math.rotation_between(pose_now, pose_goal)])


def builtin_ik(pose, q_near, fk: Callable | None = None, iterations: int = 20, damping: float = 1e-4) -> tuple[np.ndarray, bool]:
    """Damped least squares from q_near (analytic Jacobian when fk is the built-in one).
    Returns (q, converged)."""
    q = np.array(q_near, dtype=float)
    for _ in range(iterations):
        if fk is None:
            jac, t = geometric_jacobian(q)
            now = pose_math.matrix_to_pose(t)
        else:
            now = fk(q)
            jac = np.empty((6, 6))
            for j in range(6):
                dq = q.copy()
                dq[j] += 1e-6
                jac[:, j] = _pose_error(now, fk(dq)) / 1e-6
        err = _pose_error(now, pose)
        if np.linalg.norm(err[:3]) < 1e-6 and np.linalg.norm(err[3:]) < 1e-5:
            return q, True
        q = q + jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), err)
    now = builtin_fk(q) if fk is None else fk(q)
    err = _pose_error(now, pose)
    return q, bool(np.linalg.norm(err[:3]) < 1e-4 and np.linalg.norm(err[3:]) < 1e-3)


class Kinematics:
    """fk(q) → pose6; ik(pose6, q_near) → (q, ok)."""

    def __init__(self, fk: Callable, ik: Callable | None, source: str):
        self._fk, self._ik, self.source = fk, ik, source

    def fk(self, q) -> np.ndarray:
        return np.asarray(self._fk(np.asarray(q, dtype=float)), dtype=float).reshape(6)

    def ik(self, pose, q_near) -> tuple[np.ndarray, bool]:
        if self._ik is not None:
            try:
                res = self._ik(np.asarray(pose, dtype=float), np.asarray(q_near, dtype=float))
                if isinstance(res, tuple):
                    q, ok = res[0], bool(res[1])
                else:
                    q, ok = res, res is not None
                if q is not None:
                    q = np.asarray(q, dtype=float).reshape(6)
                    return q, ok and bool(np.all(np.isfinite(q)))
            except Exception as e:  # fall back to the numeric solver
                log.debug("simulator IK failed (%s); using damped least squares", e)
        return builtin_ik(pose, q_near, fk=None if self.source == "builtin" else self.fk)


def builtin() -> Kinematics:
    """The built-in DH model (flange as TCP); about half the CPU of the simulator's IK per tick."""
    return Kinematics(builtin_fk, None, "builtin")


def load_kinematics(which: str = "auto") -> Kinematics:
    """which="auto": the simulator's UR5 kinematics if importable (with fk/ik-like functions),
    else built-in; "builtin": always the built-in model."""
    if which == "builtin":
        return builtin()
    if which != "auto":
        raise ValueError(f"kinematics must be 'auto' or 'builtin', got {which!r}")
    try:
        mod = importlib.import_module("sage_jax.sim.ur5_kinematics")
    except Exception:  # module not written yet, or its package failed to import
        return Kinematics(builtin_fk, None, "builtin")
    fk = next((getattr(mod, n) for n in ("forward_pose", "forward_kinematics", "fk", "ur5_fk") if callable(getattr(mod, n, None))), None)
    ik = next((getattr(mod, n) for n in ("inverse_pose", "inverse_kinematics_nearest", "ik_nearest", "inverse_kinematics", "ik", "ur5_ik") if callable(getattr(mod, n, None))), None)
    if fk is None:
        return Kinematics(builtin_fk, None, "builtin")

    def fk6(q):
        out = np.asarray(fk(q), dtype=float)
        return pose_math.matrix_to_pose(out) if out.shape == (4, 4) else out.reshape(6)

    def ik_near(pose, q_near):
        # Accept ik(pose, q_near) returning q, (q, ok) or an array of solutions (nearest picked).
        try:  # few iterations: the arm moves a few mm per tick from the previous solution
            res = ik(pose, q_near, iters=IK_ITERATIONS)
        except TypeError:
            try:
                res = ik(pose, q_near)
            except TypeError:
                res = ik(pose)
        arr = np.asarray(res[0] if isinstance(res, tuple) else res, dtype=float)
        ok = bool(res[1]) if isinstance(res, tuple) and len(res) > 1 else True
        if arr.ndim == 2:
            arr = arr[np.all(np.isfinite(arr), axis=1)]
            if arr.size == 0:
                return None, False
            arr = arr[int(np.argmin(np.linalg.norm(_wrap(arr - q_near), axis=1)))]
            arr = q_near + _wrap(arr - q_near)
        # Check it: a sign/offset convention mismatch must not corrupt the joints.
        e_lin, e_rot = pose_math.distance(fk6(arr), pose)
        return arr, ok and e_lin < 1e-3 and e_rot < 1e-2

    try:  # sanity check both functions against each other at home
        q, ok = ik_near(fk6(HOME_Q), HOME_Q)
        if not ok:
            ik_near = None  # type: ignore[assignment]
    except Exception:
        ik_near = None  # type: ignore[assignment]
    if ik is None:
        ik_near = None  # type: ignore[assignment]
    return Kinematics(fk6, ik_near, "sage_jax.sim.ur5_kinematics")


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi
