"""Expert for sort_blocks: grasp a block of the next colour, drop it into the bin, repeat. A grasp
that missed (`sage_jax.sim.perturb.NearMiss`) is retried at once: the moves to the bin carry the block,
and one that starts with nothing held makes the expert plan anew.

Stage boundaries (the paper's ablation): ``post_placement`` switches the label when the
block drops into the bin (the simulator's own stage); ``pre_grasp`` switches it when the
gripper starts closing on the next block, so the move back to the table still belongs to
the previous stage.

Detours (``detour`` > 0, `sage_jax.collect --detour`): on an approach, with that probability, the arm
goes to hover over a block of another colour instead, waits there 2-5 steps and then comes to the right
block, while the recorded actions go to the right block and wait above it (DART's labelling, as
`sage_jax.sim.perturb`: the executed path is disturbed, the recorded one is the expert's).
A policy that has only seen the expert hover over blocks of the right colour grasps whatever block it
finds itself above (RESULTS.md, the rack reading: 16 of 20 trials grasped a block of the wrong colour);
these frames show it the way from a wrong block to a right one. Detours draw from their own random
stream, so rate 0 gives the same episodes as an expert without them.

Empty-slot detours (``empty_detour`` > 0, `sage_jax.collect --empty_detour`; the rack layouts): on an
approach, with that probability and its own random stream, the detour also stops over a rack slot that holds
no block (one emptied earlier in the episode, or never filled), before or after the wrong block, or alone
when that approach has no wrong-colour detour. Trained without them, the policy's time-outs hovered over the
slot it had emptied last (RESULTS.md, 2026-12-23 fourth sitting): no demonstration showed the arm there.

Aim detours (``aim_detour`` > 0, `sage_jax.collect --aim_detour`): on a grasp, with that probability and its own
random stream, the descent's executed target first stops `AIM_DETOUR_MM` beside the block (any direction),
`AIM_DETOUR_HEIGHT` above the table (the fingertips clear the block's top), waits 2-5 steps, moves over the
block at that height, waits as long again, and comes down onto it, while the recorded actions go straight down
and wait at the block, gripper open. The policy's own missed closes lie a median 25-37 mm off the block
(RESULTS.md, 2026-12-24); near misses show a close made that far off (and the policy copies it), these show
the same view corrected before any close. Trained with them on half the grasps (and the near misses kept),
the policy missed as many closes as far off and grasped more yellow blocks (RESULTS.md, 2026-12-24 tenth
sitting), so they are off by default.

Low aim detours (``low_aim_detour`` > 0, `sage_jax.collect --low_aim_detour`): as an aim detour, with that
probability and its own random stream, but the descent's executed target comes down to grasp height
`LOW_AIM_DETOUR_MM` beside the block, across the open jaws' line (along the fingers' faces, so the fingers come
down on either side of the block's line and not onto it; up to `LOW_AIM_DETOUR_ACROSS_MM` along the jaws),
waits 2-5 steps there and slides over the block with the gripper open, while the recorded actions go straight
down and wait at the block. This is the view of a near miss (`sage_jax.sim.perturb.NearMiss`: a close made
30-40 mm off at grasp height) corrected before the close, for use in place of the closing near misses. A grasp
draws both kinds; a low one only where the other was not drawn. Trained with them on 3 grasps in 10 (the
near misses kept), the policy missed as many closes as far off (median 26 mm) and grasped no block of an
unseen colour, and its endless trials timed out more (RESULTS.md, 2026-12-25), so they are off by default.

Pre-grasp pauses (``pregrasp_pause`` > 0, `sage_jax.collect --pregrasp_pause`): on a grasp, with that
probability and its own random stream, the descent stops over the block `PREGRASP_HEIGHT` above the table and
waits `PREGRASP_HOLD` steps before it goes down, executed and recorded alike (a waypoint of the plan, not a
detour). The policy's missed closes are the tail of its aim (held closes lie a median 10-11 mm off, missed ones
just past the 22 mm rule; RESULTS.md, 2026-12-25). From the pre-grasp height the block fills more of the
wrist view than from the hover height, and a chunk sampled during the wait aims the last descent from there.
Trained with them on 8 grasps in 10, the policy missed as many closes as far off, made 54 of 60 distracting
trials (no unseen-colour grasp) and 290 of 450 endless grasps (4 swaps); trained again with seeds 1 and 2, the
same demonstrations made 36 and 49 of 60 distracting trials, and 4 grasps in 10 made 44 of 60 (RESULTS.md,
2026-12-25), so they are off by default.
"""

from __future__ import annotations

import numpy as np

from sage_jax.sim.experts.base import CLOSED, OPEN, WaypointExpert
from sage_jax.sim.tasks import sort_blocks as sb

AIM_DETOUR_MM = (25.0, 40.0)  # how far beside the block an aim detour stops (uniform)
AIM_DETOUR_HEIGHT = (0.05, 0.07)  # the TCP's height there (m; the block's top is at 2 * HALF = 0.04)
LOW_AIM_DETOUR_MM = (25.0, 40.0)  # how far a low aim detour stops off the block along the fingers' faces
LOW_AIM_DETOUR_ACROSS_MM = 12.0  # and at most this far along the jaws' line (uniform either way)
PREGRASP_HEIGHT = (0.055, 0.07)  # the TCP's height at a pre-grasp pause (m; uniform)
PREGRASP_HOLD = (4, 8)  # the steps it waits there (uniform, inclusive)


class SortBlocksExpert(WaypointExpert):
    boundaries = ("post_placement", "pre_grasp")
    supports_detour = True

    def reset(self) -> None:
        super().reset()
        self.detour_rng = np.random.default_rng([self.seed, self.env.seed or 0, 0xDE7])
        self.empty_rng = np.random.default_rng([self.seed, self.env.seed or 0, 0xE57])
        self.aim_rng = np.random.default_rng([self.seed, self.env.seed or 0, 0xA13])
        self.low_aim_rng = np.random.default_rng([self.seed, self.env.seed or 0, 0xA14])
        self.pregrasp_rng = np.random.default_rng([self.seed, self.env.seed or 0, 0x9A5])

    def plan(self) -> None:
        task = self.env.task
        if task.done:
            self.go(self.cmd, self.width, 0.1)
            return
        if task.holding is not None:  # e.g. after a missed drop: go to the bin
            self._to_bin()
            return
        candidates = task.table_blocks(task.expected_colour)
        if not candidates:
            self.go(self.cmd, OPEN, 0.1, pause=2)
            return
        if task.layout == "rack":
            # the rack is worked from the bin's end: the block of the colour nearest the bin
            d = [np.linalg.norm(self.env.body_pos(b)[:2] - task.bin_xy) for b in candidates]
            pick = int(np.argmin(d))
        else:
            # mostly the nearest block, sometimes another one (people are not optimal)
            d = [np.linalg.norm(self.env.body_pos(b)[:2] - self.cmd[:2]) for b in candidates]
            order = list(np.argsort(d))
            pick = order[0] if self.rng.random() < 0.7 or len(order) == 1 else order[1]
        b = candidates[int(pick)]
        p = self.env.body_pos(b)
        block_yaw = self.env.body_yaw(b)
        # grasp across two faces: the tool yaw closest to the current one among block_yaw + k*pi/2
        k = np.round((self.yaw - block_yaw) / (np.pi / 2))
        yaw = float(block_yaw + k * np.pi / 2 + self.rng.uniform(-0.06, 0.06))
        hover = float(self.rng.uniform(0.10, 0.13))
        xy = p[:2] + self.jitter(0.004)
        approach = np.r_[p[:2] + self.jitter(0.015), hover]
        self.go(approach, OPEN, 0.16, yaw=yaw, pause=self.maybe_pause())
        wrong = [o for o in task.table_blocks() if task.colour(o) != task.expected_colour]
        wp = self.queue[-1]
        stops = []
        if self.detour and wrong and self.detour_rng.random() < self.detour:
            w = wrong[int(self.detour_rng.integers(len(wrong)))]
            stops.append(np.r_[self.env.body_pos(w)[:2] + self.detour_rng.uniform(-0.01, 0.01, 2), hover])
            wp.detour_hold = int(self.detour_rng.integers(2, 6))
        empty = self.empty_slots() if self.empty_detour else []
        if empty and self.empty_rng.random() < self.empty_detour:
            slot = empty[int(self.empty_rng.integers(len(empty)))]
            stop = np.r_[slot + self.empty_rng.uniform(-0.01, 0.01, 2), hover]
            stops.insert(int(self.empty_rng.integers(len(stops) + 1)), stop)
            wp.detour_hold = wp.detour_hold or int(self.empty_rng.integers(2, 6))
        if stops:
            wp.detour = np.stack(stops)
            start = self.queue[-2].pos if len(self.queue) > 1 else self.cmd
            wp.pause += self.detour_steps(start, approach, wp.detour, wp.detour_hold, wp.speed)
            wp.tag = "detour"
        self.go(np.r_[xy, hover], OPEN, 0.08)
        if self.pregrasp_pause and self.pregrasp_rng.random() < self.pregrasp_pause:
            h = float(self.pregrasp_rng.uniform(*PREGRASP_HEIGHT))
            hold = int(self.pregrasp_rng.integers(PREGRASP_HOLD[0], PREGRASP_HOLD[1] + 1))
            self.go(np.r_[xy, h], OPEN, 0.08, pause=hold, tag="pregrasp_pause")
        self.go(np.r_[xy, sb.HALF + float(self.rng.uniform(-0.003, 0.004))], OPEN, 0.09)
        high = bool(self.aim_detour) and self.aim_rng.random() < self.aim_detour
        low = bool(self.low_aim_detour) and self.low_aim_rng.random() < self.low_aim_detour
        if high:
            self._aim_detour(self.queue[-1], self.queue[-2].pos, xy)
        elif low:
            self._low_aim_detour(self.queue[-1], self.queue[-2].pos, xy, yaw)
        self.go(self.queue[-1].pos, CLOSED, 0.05, pause=int(self.rng.integers(3, 6)), tag="grasp")
        self.go(np.r_[xy, hover + 0.02], CLOSED, 0.1)
        self._to_bin()

    def _aim_detour(self, wp, start, xy) -> None:
        """Make the descent ``wp`` (from ``start``) an aim detour: a stop beside the block at ``xy``."""
        angle = self.aim_rng.uniform(0, 2 * np.pi)
        off = self.aim_rng.uniform(*AIM_DETOUR_MM) / 1000.0
        height = self.aim_rng.uniform(*AIM_DETOUR_HEIGHT)
        # beside the block, then over it at the same height (the fingertips stay above its top), then down
        stops = np.stack([np.r_[xy + off * np.array([np.cos(angle), np.sin(angle)]), height], np.r_[xy, height]])
        wp.detour, wp.detour_hold = stops, int(self.aim_rng.integers(2, 6))
        wp.pause += self.detour_steps(start, wp.pos, stops, wp.detour_hold, wp.speed)
        wp.tag = "aim_detour"

    def _low_aim_detour(self, wp, start, xy, yaw: float) -> None:
        """Make the descent ``wp`` (from ``start``) a low aim detour: a stop at grasp height beside the block at
        ``xy``, off along the fingers' faces (the tool's y axis at ``yaw``, `base.rot_z(yaw) @ R_DOWN`)."""
        along = np.array([np.cos(yaw), np.sin(yaw)])  # the fingers' faces: flange y in the base frame
        jaws = np.array([-np.sin(yaw), np.cos(yaw)])  # the jaws' line: flange x, the fingers' slide axis
        off = self.low_aim_rng.uniform(*LOW_AIM_DETOUR_MM) * self.low_aim_rng.choice([-1.0, 1.0])
        across = self.low_aim_rng.uniform(-LOW_AIM_DETOUR_ACROSS_MM, LOW_AIM_DETOUR_ACROSS_MM)
        stop = np.r_[xy + (off * along + across * jaws) / 1000.0, wp.pos[2]]
        wp.detour, wp.detour_hold = stop, int(self.low_aim_rng.integers(2, 6))
        wp.pause += self.detour_steps(start, wp.pos, stop, wp.detour_hold, wp.speed)
        wp.tag = "low_aim_detour"

    def empty_slots(self) -> list[np.ndarray]:
        """The rack's slot centres (xy) with no block on the table within 3 cm (none off the rack layouts)."""
        task = self.env.task
        if task.layout != "rack":
            return []
        return task.free_slots([(self.env.body_pos(b)[:2], 0.03) for b in task.table_blocks()])

    def _to_bin(self) -> None:
        task = self.env.task
        drop = task.bin_xy + self.jitter(0.02)
        h = float(self.rng.uniform(0.13, 0.16))
        self.go(np.r_[drop, h], CLOSED, 0.16, yaw=float(self.rng.uniform(-0.3, 0.3)), carries=True)
        self.go(np.r_[drop, sb.BIN_HEIGHT + 0.05], CLOSED, 0.08, pause=self.maybe_pause(0.3, 2), carries=True)
        self.go(np.r_[drop, sb.BIN_HEIGHT + 0.05], OPEN, 0.05, pause=int(self.rng.integers(2, 4)), tag="release",
                carries=True)
        self.go(np.r_[drop, h], OPEN, 0.1, pause=self.maybe_pause(0.4, 3))

    def stage_labels(self, stages: np.ndarray) -> np.ndarray:
        stages = np.asarray(stages, np.int32)
        if self.boundary == "post_placement":
            return stages
        # pre_grasp: stage k starts at the close command that led to the k-th grasp
        closes = [s for tag, s in self.events if tag == "grasp"]
        attaches = [s for kind, _, s in self.env.task.events if kind == "grasp"]
        labels = np.zeros_like(stages)
        K = self.env.spec.num_stages
        for k, a in enumerate(attaches):
            start = max([c for c in closes if c <= a], default=a)
            labels[start:] = k % K
        return labels
