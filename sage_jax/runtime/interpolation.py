"""Pose trajectories between timestamped waypoints: linear position, slerp rotation, linear gripper.

A pose is float64 [7]: TCP xyz (3), axis-angle (3), gripper width (1), robot base frame.
Times are ``time.monotonic()`` seconds.  Outside the knot range the trajectory holds its
first/last pose.  Speed caps are enforced when waypoints are scheduled: a waypoint that
would need a faster move than ``max_pos_speed`` (m/s) or ``max_rot_speed`` (rad/s) is
pushed later in time, and so is everything after it.
"""

from __future__ import annotations

import numpy as np


# ---------------------------------------------------------------------------- rotations
def rotvec_to_quat(rv) -> np.ndarray:
    """Axis-angle [3] -> unit quaternion (w, x, y, z)."""
    rv = np.asarray(rv, np.float64)
    angle = float(np.linalg.norm(rv))
    if angle < 1e-12:
        return np.array([1.0, 0.5 * rv[0], 0.5 * rv[1], 0.5 * rv[2]]) / np.sqrt(1.0 + 0.25 * angle * angle)
    axis = rv / angle
    return np.concatenate([[np.cos(0.5 * angle)], np.sin(0.5 * angle) * axis])


def quat_to_rotvec(q) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> axis-angle [3] with angle in [0, pi]."""
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-12:
        return 2.0 * q[1:]
    angle = 2.0 * np.arctan2(s, q[0])
    return q[1:] / s * angle


def slerp(q0, q1, s: float) -> np.ndarray:
    """Spherical interpolation along the shorter arc, s in [0, 1]."""
    q0 = np.asarray(q0, np.float64)
    q1 = np.asarray(q1, np.float64)
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(min(dot, 1.0))
    sin_theta = np.sin(theta)
    return (np.sin((1.0 - s) * theta) * q0 + np.sin(s * theta) * q1) / sin_theta


def rotation_distance(rv0, rv1) -> float:
    """Angle (rad) of the relative rotation between two axis-angle vectors."""
    dot = abs(float(np.dot(rotvec_to_quat(rv0), rotvec_to_quat(rv1))))
    return 2.0 * float(np.arccos(min(dot, 1.0)))


def interpolate_pose(p0, p1, s: float) -> np.ndarray:
    """Pose [7] at fraction s between p0 and p1 (lerp xyz and width, slerp rotation)."""
    p0 = np.asarray(p0, np.float64)
    p1 = np.asarray(p1, np.float64)
    out = p0 + s * (p1 - p0)
    out[3:6] = quat_to_rotvec(slerp(rotvec_to_quat(p0[3:6]), rotvec_to_quat(p1[3:6]), s))
    return out


def min_duration(p0, p1, max_pos_speed: float, max_rot_speed: float) -> float:
    """Shortest time (s) to go from p0 to p1 within the speed caps."""
    d_pos = float(np.linalg.norm(np.asarray(p1[:3], np.float64) - np.asarray(p0[:3], np.float64)))
    d_rot = rotation_distance(p0[3:6], p1[3:6])
    return max(d_pos / max_pos_speed, d_rot / max_rot_speed)


# ---------------------------------------------------------------------------- trajectory
class PoseTrajectory:
    """Piecewise pose trajectory. Immutable: scheduling returns a new trajectory."""

    def __init__(self, times, poses):
        times = np.asarray(times, np.float64).reshape(-1)
        poses = np.asarray(poses, np.float64).reshape(len(times), 7)
        if len(times) == 0:
            raise ValueError("PoseTrajectory needs at least one waypoint")
        if np.any(np.diff(times) <= 0):
            raise ValueError(f"PoseTrajectory waypoint times must increase strictly, got {times.tolist()}")
        self.times = times
        self.poses = poses

    @staticmethod
    def hold(pose, t: float) -> "PoseTrajectory":
        return PoseTrajectory([t], [pose])

    @property
    def end_time(self) -> float:
        return float(self.times[-1])

    def __call__(self, t: float) -> np.ndarray:
        times = self.times
        if t <= times[0]:
            return self.poses[0].copy()
        if t >= times[-1]:
            return self.poses[-1].copy()
        i = int(np.searchsorted(times, t, side="right")) - 1
        s = (t - times[i]) / (times[i + 1] - times[i])
        return interpolate_pose(self.poses[i], self.poses[i + 1], s)

    def replace_tail(self, times, poses, now: float, max_pos_speed: float, max_rot_speed: float) -> "PoseTrajectory":
        """Keep the pose at ``now`` and replace everything after it by the given waypoints.

        Waypoints at or before ``now`` are ignored.  Each kept waypoint is delayed as
        needed so that no segment exceeds the speed caps.
        """
        times = np.asarray(times, np.float64).reshape(-1)
        poses = np.asarray(poses, np.float64).reshape(len(times), 7)
        out_t = [float(now)]
        out_p = [self(now)]
        for t, p in zip(times, poses):
            if t <= now:
                continue
            t = max(float(t), out_t[-1] + min_duration(out_p[-1], p, max_pos_speed, max_rot_speed), out_t[-1] + 1e-6)
            out_t.append(t)
            out_p.append(p)
        return PoseTrajectory(out_t, out_p)
