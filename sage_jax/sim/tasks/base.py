"""What a task adds to the shared scene: objects, randomisation, stage logic, success checks.

A task keeps the ground truth of the paper's protocol: ``stage`` (the stage the robot is
working on now, in [0, K)), ``completed`` (stages finished in order), ``failed`` (a
wrong-order action, which ends the trial) and ``events`` (what happened at which control
step, e.g. ``("grasp", "red_1", step)``), from which `sage_jax.sim.labels` derives
per-frame stage labels under either stage-boundary definition.
"""

from __future__ import annotations

import colorsys
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from sage_jax.sim.env import SimEnv

# Workspace in front of the arm (base frame, metres), where objects are placed.
X_RANGE = (-0.64, -0.34)
Y_RANGE = (-0.26, 0.26)


class Task:
    name: str = ""
    stage_names: Sequence[str] = ()
    max_steps: int = 400  # a generous evaluation horizon at 10 Hz
    # Raised when the scene or the expert changes what a demonstration looks like, so that `collect` does not
    # append new episodes to a dataset of the old kind (datasets that record none are version 1).
    version: int = 1

    def __init__(self, variant: str | None):
        self.variant = variant
        self.env: "SimEnv | None" = None
        # strict: a wrong-order action ends the trial as a failure. The causality test
        # (evaluate --inject_states) turns it off and only logs ("wrong", reason, step).
        self.strict = True
        self.reset_state()

    # ----------------------------------------------------------------- scene
    def objects_xml(self) -> str:
        raise NotImplementedError

    grip_widths: dict[str, float] = {}  # every graspable object: name -> grip width (m)

    def graspable(self) -> dict[str, float]:
        """Objects that can be grasped now: name -> grip width (m)."""
        return {}

    def graspable_width(self, name: str) -> float:
        return self.grip_widths[name]

    # ----------------------------------------------------------------- episode
    def reset_state(self) -> None:
        self.completed = 0
        self.failed = False
        self.failure_reason = ""
        self.events: list[tuple[str, str, int]] = []
        self.done_flag = False

    def reset(self, rng: np.random.Generator) -> None:
        raise NotImplementedError

    def update(self, dt: float) -> None:
        """Called after every controller sub-step (contacts, springs, success checks)."""

    def on_grasp(self, name: str) -> None:
        pass

    def on_release(self, name: str) -> None:
        pass

    # ----------------------------------------------------------------- ground truth
    @property
    def num_stages(self) -> int:
        return len(self.stage_names)

    @property
    def stage(self) -> int:
        return int(min(self.completed, self.num_stages - 1))

    @property
    def done(self) -> bool:
        return self.failed or self.completed >= self.num_stages or self.done_flag

    @property
    def stages_needed(self) -> int:
        """Stages an episode must complete in order to succeed."""
        return self.num_stages

    @property
    def succeeded(self) -> bool:
        """The episode ended with ``stages_needed`` stages completed and nothing done out of order."""
        return self.done and not self.failed and self.completed >= self.stages_needed

    def fail(self, reason: str) -> None:
        if not self.strict:
            if not self.events or self.events[-1][:2] != ("wrong", reason):
                self.log("wrong", reason)
            return
        if not self.failed and not self.done:
            self.failed = True
            self.failure_reason = reason
            self.log("failure", reason)

    def complete_stage(self) -> None:
        self.log("stage_completed", self.stage_names[self.stage])
        self.completed += 1

    def log(self, kind: str, what: str) -> None:
        self.events.append((kind, what, self.env.step_count if self.env is not None else 0))

    def info(self) -> dict:
        return {"failure_reason": self.failure_reason}


def sample_positions(rng: np.random.Generator, n: int, min_dist: float, x_range=X_RANGE, y_range=Y_RANGE,
                     avoid: Sequence[tuple[np.ndarray, float]] = (), tries: int = 300, restarts: int = 200) -> np.ndarray:
    """n xy positions at least ``min_dist`` apart (and clear of each (centre, radius) in avoid).

    Sequential rejection sampling, restarted from scratch when a layout gets stuck.
    """
    for _ in range(restarts):
        out: list[np.ndarray] = []
        for _ in range(tries):
            p = np.array([rng.uniform(*x_range), rng.uniform(*y_range)])
            if all(np.linalg.norm(p - q) >= min_dist for q in out) and all(
                    np.linalg.norm(p - c) >= r for c, r in avoid):
                out.append(p)
                if len(out) == n:
                    return np.stack(out)
    raise RuntimeError(f"could not place {n} objects {min_dist} m apart in x {x_range}, y {y_range}")


def hue_colour(rng: np.random.Generator, hues, saturation=(0.6, 0.95), value=(0.6, 0.95),
               weights=None) -> np.ndarray:
    """An RGBA colour drawn from hue ranges (degrees, ``((lo, hi), ...)``, each range weighted by its width,
    or by ``weights`` where given), with saturation and value uniform in their ranges: the colours of the
    :clutter variants' extra objects."""
    weights = np.array([hi - lo for lo, hi in hues] if weights is None else weights, float)
    if weights.shape != (len(hues),) or np.any(weights < 0) or weights.sum() <= 0:
        raise ValueError(f"weights={weights.tolist()}: expected {len(hues)} non-negative weights, one per hue range")
    lo, hi = hues[int(rng.choice(len(weights), p=weights / weights.sum()))]
    hue = (rng.uniform(lo, hi) % 360.0) / 360.0
    s, v = rng.uniform(*saturation), rng.uniform(*value)
    return np.array([*colorsys.hsv_to_rgb(hue, s, v), 1.0])
