"""Expert for wipe_dish: pick up the cloth, dip it, come back up to the same spot, wipe in circles.

The hover above the basin before and after the dip is the ambiguous moment: a wet cloth
looks like a dry one.
"""

from __future__ import annotations

import numpy as np

from sage_jax.sim.experts.base import CLOSED, OPEN, WaypointExpert
from sage_jax.sim.tasks import wipe_dish as wd


class WipeDishExpert(WaypointExpert):
    def plan(self) -> None:
        task = self.env.task
        if task.done:
            self.go(self.cmd, self.width, 0.1)
            return
        if not task.held:
            p = self.env.body_pos("cloth")
            yaw = self.env.body_yaw("cloth") + float(self.rng.uniform(-0.08, 0.08))
            hover = float(self.rng.uniform(0.10, 0.13))
            xy = p[:2] + self.jitter(0.005)
            self.go(np.r_[p[:2] + self.jitter(0.015), hover], OPEN, 0.16, yaw=yaw, pause=self.maybe_pause())
            self.go(np.r_[xy, hover], OPEN, 0.08)
            self.go(np.r_[xy, wd.CLOTH_HALF[2] + float(self.rng.uniform(-0.002, 0.003))], OPEN, 0.09)
            self.go(self.queue[-1].pos, CLOSED, 0.05, pause=int(self.rng.integers(3, 6)), tag="grasp")
            self.go(np.r_[xy, hover + 0.03], CLOSED, 0.1)
            return
        if not task.wet:
            b = task.xy["basin"] + self.jitter(0.015)
            hover = float(self.rng.uniform(0.14, 0.17))
            self.go(np.r_[b, hover], CLOSED, 0.16, yaw=float(self.rng.uniform(-0.3, 0.3)), pause=self.maybe_pause(0.5))
            self.go(np.r_[b, wd.WATER_Z - 0.02 + float(self.rng.uniform(-0.004, 0.004))], CLOSED, 0.09,
                    pause=int(self.rng.integers(2, 5)), tag="dip")
            self.go(np.r_[b + self.jitter(0.003), hover + float(self.rng.uniform(-0.005, 0.005))], CLOSED, 0.09,
                    pause=self.maybe_pause(0.5))
            return
        # wipe: circles over the stain
        c = task.xy["dish"] + self.jitter(0.01)
        r = float(self.rng.uniform(0.025, 0.035))
        z = wd.DISH_TOP + wd.CLOTH_HALF[2] + float(self.rng.uniform(0.0, 0.004))
        phase = float(self.rng.uniform(0, 2 * np.pi))
        self.go(np.r_[c + [r * np.cos(phase), r * np.sin(phase)], 0.11], CLOSED, 0.16)
        self.go(np.r_[c + [r * np.cos(phase), r * np.sin(phase)], z], CLOSED, 0.08, tag="wipe")
        direction = 1.0 if self.rng.random() < 0.5 else -1.0
        for i in range(1, 26):
            a = phase + direction * 2 * np.pi * i / 12
            self.go(np.r_[c + [r * np.cos(a), r * np.sin(a)], z], CLOSED, 0.09)
