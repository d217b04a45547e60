"""Disturbances injected into the scripted expert's executed actions (DART-style data collection).

A policy trained only on an expert's clean paths never sees the arm off those paths, so it has not
learned how to come back when its own errors put it there: on push_buttons a policy 4 cm to the side of
a button kept dipping where it was. With `ActionPerturbation`, the collector executes the expert's
target plus a slowly built-up offset of the TCP, but records the expert's own target as the action.
The dataset then holds frames with the arm off the path, each labelled with the expert's target,
i.e. the way back (the idea of Laskey et al. 2017, "DART: Noise Injection for Robust Imitation
Learning"). The observed proprioception follows the disturbed arm while the recorded actions do not,
so the actions can no longer be read off the last two TCP poses.

An event starts with probability ``rate`` per control step while none is running. Its offset grows
linearly over 3-6 steps to a random table-plane vector of length 0.4-1.0 × ``scale`` metres, holds for
0-5 steps and is then released at once (the expert's target applies again and the arm returns to
it). Only the TCP position is disturbed; the rotation and the gripper command are executed as given.
Everything is drawn from the episode seed.
"""

from __future__ import annotations

import numpy as np


class ActionPerturbation:
    """Offsets for the TCP xyz of executed actions; ``scale`` = 0 disturbs nothing."""

    def __init__(self, scale: float, seed: int, rate: float = 0.04):
        if scale < 0:
            raise ValueError(f"perturbation scale must be >= 0 metres, got {scale}")
        if not 0 <= rate <= 1:
            raise ValueError(f"perturbation rate must be a probability per step in [0, 1], got {rate}")
        self.scale, self.rate = float(scale), float(rate)
        self.rng = np.random.default_rng([int(seed), 0x5E7])
        self._target = np.zeros(3)
        self._ramp = self._hold = self._step = 0

    @property
    def active(self) -> bool:
        return self._ramp > 0

    def offset(self) -> np.ndarray:
        """The offset for this control step's executed action (and advance by one step)."""
        if self.scale == 0:
            return np.zeros(3)
        if not self.active:
            if self.rng.random() >= self.rate:
                return np.zeros(3)
            angle = self.rng.uniform(0, 2 * np.pi)
            length = self.scale * self.rng.uniform(0.4, 1.0)
            self._target = np.array([np.cos(angle), np.sin(angle), 0.0]) * length
            self._ramp, self._hold, self._step = int(self.rng.integers(3, 7)), int(self.rng.integers(0, 6)), 0
        self._step += 1
        out = self._target * min(1.0, self._step / self._ramp)
        if self._step >= self._ramp + self._hold:
            self._ramp = 0  # released: the next step executes the expert's target again
        return out

    def apply(self, action: np.ndarray) -> np.ndarray:
        """The action to execute: ``action`` (float[7], absolute TCP xyz first) with this step's offset."""
        out = np.array(action, np.float32, copy=True)
        out[:3] += self.offset().astype(np.float32)
        return out


# What a near miss does at each tagged expert segment (the tags of `experts.base.Waypoint`), and how
# far: a press or a grasp lands beside its target in the table plane, a dip stops above the water.
# The distances clear each task's tolerance even after the expert's own aim jitter: a press counts
# within 24 mm of the cap's centre (aim jitter up to 8.5 mm), a grasp within 22 mm of the object's
# (jitter up to 7 mm); the dip aims 16-24 mm under the water line. They stay short of every other
# target: buttons are >= 110 mm apart, blocks >= 75 mm.
NEAR_MISS = {
    "press": ("planar", (0.034, 0.044)),
    "grasp": ("planar", (0.030, 0.040)),
    "dip": ("above", (0.030, 0.040)),
}
NEAR_MISS_RAMP = 4  # control steps over which a near miss's offset builds up


class NearMiss:
    """Missed presses, grasps and dips that the expert then retries (``rate`` = 0: none).

    A policy's own failures look like this: a dip just beside the button, a close beside the block, a
    cloth that stopped short of the water. A state estimator trained only on successful attempts has
    never seen one, and takes it for the success it resembles (measured on push_buttons: the estimate
    moved on after a dip 31 mm off the first button; on wipe_dish: it switched to wiping with a dry
    cloth). Here each tagged attempt of the expert (a press, a grasp, a dip; ``tags`` picks which
    kinds, all by default) misses with probability ``rate``: from the start of the segment before it
    (the descent) to the end of the segment after it (the rise), the executed TCP target is offset as
    `NEAR_MISS` says, building up over `NEAR_MISS_RAMP` steps, then released at once. The recorded
    actions stay the expert's, aimed at the target, and the stage labels stay on the stage whose attempt
    failed. The expert plans from the simulator's state, so it sees the miss and tries again. With
    `ActionPerturbation` as well, its offset adds to the miss's and may now and then cancel part of it.

    A missed grasp is recorded as the expert's close and rise too, although a policy then learns to close
    30-40 mm off the block now and then. Recording that close and rise as the open gripper held at the block
    instead was tried on sort_blocks: the policy then opened just after grasps that held and dropped the
    block, and the last stage fell from 0.90 to 0.80 (RESULTS.md, 2026-12-21).

    `off_target` says, after each ``offset``, whether this step is the failed attempt itself (the close,
    press or dip made off target, and the rise after it). The collector writes it into the episode's
    ``action_weight`` (0 there), so that training can leave those actions out of the denoiser's loss
    (``train.skip_missed_actions``) while their frames still train the state transition. On sort_blocks
    that was worse too (last stage 0.70 against 0.90, more time-outs; RESULTS.md, 2026-12-21, second
    sitting), so it is off by default.
    """

    def __init__(self, rate: float, seed: int, tags=tuple(NEAR_MISS)):
        if not 0 <= rate <= 1:
            raise ValueError(f"near-miss rate must be a probability per attempt in [0, 1], got {rate}")
        unknown = sorted(set(tags) - set(NEAR_MISS))
        if unknown:
            raise ValueError(f"near-miss tags {unknown}: expected some of {sorted(NEAR_MISS)}")
        self.rate = float(rate)
        self.tags = tuple(tags)
        self.rng = np.random.default_rng([int(seed), 0x4E4D])
        self._offset = np.zeros(3)
        self._until = -1  # the expert segment index after which the miss is released
        self._seen = -1  # the last expert segment index looked at
        self._step = 0
        self._attempt = -1  # the expert segment index of the missed attempt itself
        self.misses = 0
        self.off_target = False  # this step is the missed attempt or the rise after it

    @property
    def active(self) -> bool:
        return self._until >= 0

    def offset(self, expert) -> np.ndarray:
        """The offset for this control step's executed action (and advance by one step), given the
        expert (a `WaypointExpert`) after its ``act`` of this step."""
        self.off_target = False
        if self.rate == 0:
            return np.zeros(3)
        index = expert.segment_index
        if self.active and index > self._until:
            self._until = -1
        if index != self._seen:
            self._seen = index
            tag = expert.next_tag
            if not self.active and tag in self.tags and self.rng.random() < self.rate:
                kind, (lo, hi) = NEAR_MISS[tag]
                length = self.rng.uniform(lo, hi)
                if kind == "planar":
                    angle = self.rng.uniform(0, 2 * np.pi)
                    self._offset = np.array([np.cos(angle), np.sin(angle), 0.0]) * length
                else:
                    self._offset = np.array([0.0, 0.0, length])
                self._until, self._attempt, self._step = index + 2, index + 1, 0
                self.misses += 1
        if not self.active:
            return np.zeros(3)
        self.off_target = index >= self._attempt
        self._step += 1
        return self._offset * min(1.0, self._step / NEAR_MISS_RAMP)
