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
