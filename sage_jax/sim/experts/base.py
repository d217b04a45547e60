"""A scripted expert that follows waypoints with human-like variation.

Each task expert plans the next sub-task from the simulator's privileged state whenever
its waypoint queue runs dry, so it is closed loop (a missed press is retried). Variation
from the expert's seed: an episode speed factor and per-segment speed jitter, approach
offsets and heights, random pauses, small yaw changes and action noise.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sage_jax.sim import ur5_kinematics as kin

# Tool pointing down, tool x along base y: the arm's home orientation.
R_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
OPEN = 0.085
CLOSED = 0.0


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclasses.dataclass
class Waypoint:
    pos: np.ndarray  # TCP xyz target
    width: float  # gripper width command (applied when the segment starts)
    speed: float  # m/s
    yaw: float | None = None  # tool yaw about base z (None: keep)
    pause: int = 0  # control steps to hold after arriving
    tag: str = ""  # e.g. "grasp" (the close command), logged in expert.events
    carries: bool = False  # the segment moves a held object: if nothing is held at its start, plan anew
    # a detour (`SortBlocksExpert`'s wrong-colour approach, or its aim detour beside the block): from the
    # segment's start the executed TCP target goes to each stop of ``detour`` (xyz [3] or stops [k, 3]) in turn,
    # waits ``detour_hold`` steps at each and comes back to the plan, at the segment's speed, while the recorded
    # actions follow the plan (DART's labelling: the dataset holds the way back, not the detour). The segment's
    # pause must cover the detour's extra time (`detour_steps`).
    detour: np.ndarray | None = None
    detour_hold: int = 0


class WaypointExpert:
    """Base class: subclasses implement ``plan()`` to append waypoints for the next sub-task."""

    boundaries = ("post_placement",)
    supports_detour = False  # whether ``plan`` makes detours
    detour = 0.0  # probability of a detour per approach, where supported (set before the episode)
    empty_detour = 0.0  # probability per approach of a detour stop over an empty place, where supported
    aim_detour = 0.0  # probability per grasp that the descent first stops beside the object, where supported
    low_aim_detour = 0.0  # the same, the stop at grasp height and the way over it a slide (where supported)
    pregrasp_pause = 0.0  # probability per grasp of a stop over the object before the last descent (where supported)

    def __init__(self, env, seed: int = 0, boundary: str = "post_placement"):
        if boundary not in self.boundaries:
            raise ValueError(f"unknown stage boundary {boundary!r} for task {env.spec.task!r}; "
                             f"valid: {', '.join(self.boundaries)}")
        self.env = env
        self.seed = int(seed)
        self.boundary = boundary
        self._episode_seed: int | None = None
        self._last_step = -1
        self.rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------ episode state
    def reset(self) -> None:
        env = self.env
        self._episode_seed = env.seed
        self.rng = np.random.default_rng([self.seed, env.seed or 0])
        self.speed_factor = float(self.rng.uniform(0.75, 1.3))
        self.noise = float(self.rng.uniform(0.0005, 0.0015))
        self.queue: list[Waypoint] = []
        T = env.tcp_matrix()
        self.cmd = T[:3, 3].copy()
        self.home = T[:3, 3].copy()  # the TCP position at reset (the arm's home pose, jittered)
        self.yaw = float(np.arctan2(T[1, 0], T[0, 0]) - np.arctan2(R_DOWN[1, 0], R_DOWN[0, 0]))
        self.yaw = float((self.yaw + np.pi) % (2 * np.pi) - np.pi)
        self.width = env.gripper_width()
        self.executed_offset = np.zeros(3)  # executed minus recorded TCP xyz of the last action (detours)
        self._detour: dict | None = None  # the detour under way: executed target, target, phase, hold left
        self._pause_left: int | None = None
        self.events: list[tuple[str, int]] = []
        self.segment_index = -1  # how many segments have started, minus one
        self.next_tag = ""  # the tag of the segment queued after the one that started last

    def _ensure_episode(self) -> None:
        """Start over when the environment was reset since the last action."""
        step = self.env.step_count
        if self._last_step < 0 or self._episode_seed != self.env.seed or step < self._last_step:
            self.reset()
        self._last_step = step

    # ------------------------------------------------------------------ helpers for plans
    def jitter(self, scale: float, n: int = 2) -> np.ndarray:
        return self.rng.uniform(-scale, scale, n)

    def speed(self, base: float) -> float:
        return base * self.speed_factor * float(self.rng.uniform(0.85, 1.15))

    def maybe_pause(self, p: float = 0.3, most: int = 4) -> int:
        return int(self.rng.integers(1, most + 1)) if self.rng.random() < p else 0

    def go(self, pos, width: float | None = None, speed: float = 0.2, yaw: float | None = None,
           pause: int = 0, tag: str = "", carries: bool = False) -> None:
        last_width = self.queue[-1].width if self.queue else self.width
        self.queue.append(Waypoint(np.asarray(pos, np.float64), last_width if width is None else width,
                                   self.speed(speed), yaw, pause, tag, carries))

    def detour_steps(self, start, pos, detour, hold: int, speed: float) -> int:
        """Extra pause for a segment from ``start`` to ``pos`` at ``speed`` (as `go` scaled it) whose executed
        target detours to each stop of ``detour`` ([3] or [k, 3]) for ``hold`` steps: the plan waits at ``pos``
        until the arm is back."""
        v = speed / self.env.fps
        path = np.vstack([start, np.reshape(detour, (-1, 3)), pos])
        out = np.linalg.norm(np.diff(path, axis=0), axis=1).sum() - np.linalg.norm(pos - start)
        k = len(path) - 2
        return int(np.ceil(out / v)) + k * (hold + 2)

    def plan(self) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------------ acting
    def act(self, obs=None) -> np.ndarray:
        """The next action float32[7]: absolute TCP xyz, axis-angle, gripper width. During a detour this is
        the recorded action, and the executed one adds ``executed_offset`` to its xyz."""
        self._ensure_episode()
        if self.queue and self._pause_left is None and self.queue[0].carries and self.env.attached is None:
            self.queue.clear()  # the grasp before it missed (or the object was lost): try again
        if not self.queue:
            self.plan()
        dt = 1.0 / self.env.fps
        if self.queue:
            wp = self.queue[0]
            if self._pause_left is None:  # segment start
                self.segment_index += 1
                self.next_tag = self.queue[1].tag if len(self.queue) > 1 else ""
                if wp.tag:
                    self.events.append((wp.tag, self.env.step_count))
                self.width = wp.width
                self._pause_left = -1
                if wp.detour is not None:
                    stops = list(np.reshape(wp.detour, (-1, 3)))
                    self._detour = {"at": self.cmd.copy(), "to": stops[0], "next": stops[1:],
                                    "hold": wp.detour_hold, "each": wp.detour_hold, "speed": wp.speed}
            d = wp.pos - self.cmd
            dist = float(np.linalg.norm(d))
            step = wp.speed * dt
            self.cmd = wp.pos.copy() if dist <= step else self.cmd + d * (step / dist)
            if wp.yaw is not None:
                dy = (wp.yaw - self.yaw + np.pi) % (2 * np.pi) - np.pi
                self.yaw += float(np.clip(dy, -0.6 * dt * self.speed_factor, 0.6 * dt * self.speed_factor))
            arrived = dist <= step and (wp.yaw is None or abs((wp.yaw - self.yaw + np.pi) % (2 * np.pi) - np.pi) < 1e-3)
            if arrived:
                if self._pause_left == -1:
                    self._pause_left = wp.pause
                if self._pause_left <= 0:
                    self.queue.pop(0)
                    self._pause_left = None
                else:
                    self._pause_left -= 1
        self.executed_offset = self._detour_step(dt)
        pos = self.cmd + self.rng.normal(0.0, self.noise, 3)
        rv = kin.canonical_rotvec(rot_z(self.yaw) @ R_DOWN)
        return np.concatenate([pos, rv, [self.width]]).astype(np.float32)

    def _detour_step(self, dt: float) -> np.ndarray:
        """Advance the detour's executed target one step (out to each stop, hold, back to the plan); its
        offset."""
        d = self._detour
        if d is None:
            return np.zeros(3)
        goal = d["to"] if d["hold"] >= 0 else self.cmd
        to = goal - d["at"]
        n, step = float(np.linalg.norm(to)), d["speed"] * dt
        d["at"] = goal.copy() if n <= step else d["at"] + to * (step / n)
        if n <= step:
            if d["hold"] == 0 and d["next"]:  # on to the next stop
                d["to"], d["next"], d["hold"] = d["next"][0], d["next"][1:], d["each"]
            elif d["hold"] >= 0:
                d["hold"] -= 1  # -1: on the way back
            else:
                self._detour = None
                return np.zeros(3)
        return d["at"] - self.cmd

    # ------------------------------------------------------------------ labels
    def stage_labels(self, stages: np.ndarray) -> np.ndarray:
        """Per-frame stage labels under this expert's boundary definition (default: the simulator's stage)."""
        return np.asarray(stages, np.int32)
