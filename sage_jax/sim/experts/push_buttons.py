"""Expert for push_buttons: from the survey pose (the home pose, where the wrist camera sees every
button) go to the next button, press it, come back up to the same hover, and return to the survey pose.

The hover before a press and the hover after it, and the survey pose between presses, are the ambiguous
moments: the buttons have sprung back and the view is the same, only the stage differs.
"""

from __future__ import annotations

import numpy as np

from sage_jax.sim.experts.base import CLOSED, WaypointExpert
from sage_jax.sim.tasks import push_buttons as pb


class PushButtonsExpert(WaypointExpert):
    def plan(self) -> None:
        task = self.env.task
        if task.done:
            self.go(self.cmd, CLOSED, 0.1)
            return
        b = pb.ORDER[task.completed]
        p = task.positions[b]
        xy = p[:2] + self.jitter(0.006)
        hover = float(self.rng.uniform(0.09, 0.12))
        yaw = float(self.rng.uniform(-0.25, 0.25))
        approach = np.r_[p[:2] + self.jitter(0.012), hover]
        self.go(approach, CLOSED, 0.15, yaw=yaw, pause=self.maybe_pause())
        self.go(np.r_[xy, hover], CLOSED, 0.1)
        self.go(np.r_[xy, pb.CAP_TOP + 0.02], CLOSED, 0.09)
        # hold the press 0.2-0.4 s at the bottom, as people do: a chunk averaged over the demonstrations'
        # timing then still reaches the bottom (with 0-2 steps a policy's dip stopped 0.3 mm short)
        self.go(np.r_[xy, pb.PRESS_TARGET], CLOSED, 0.05, pause=int(self.rng.integers(2, 5)), tag="press")
        self.go(np.r_[xy, hover + float(self.rng.uniform(-0.005, 0.005))], CLOSED, 0.09,
                pause=self.maybe_pause(0.5, 3))
        if task.completed + 1 < task.num_stages:  # back to where the next button is in view
            survey = self.home + np.r_[self.jitter(0.015), float(self.rng.uniform(-0.015, 0.01))]
            self.go(survey, CLOSED, 0.2, yaw=float(self.rng.uniform(-0.1, 0.1)), pause=self.maybe_pause(0.3, 3))
