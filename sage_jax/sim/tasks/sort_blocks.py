"""sort_blocks: put red, blue, red, blue blocks into the bin (4 stages, 2 alternating hidden states).

Blocks dropped through the bin's opening vanish from view, so the tray never shows how
many went in, and with several blocks of each colour on the table the views at each red
(or blue) grasp look alike. Grasping a block of the wrong colour is a wrong-order failure.

``endless``: the table is restocked after every placement to keep >= 2 red and >= 2 blue
blocks; the trial counts consecutive correct grasps until the first wrong one or 50 (``goal``).
Demonstrations of it end earlier (`sage_jax.collect --placements N` sets ``goal``): after the 4th placement
the stage wraps from blue_2 to red_1, a transition the standard task's demonstrations never show.

``clutter``: a variant to train on, not to report. The endless variant (the same scene for the same seed,
restocked the same way), plus 0-2 blocks of a random colour per scene in the rack's free slots. Their
colours are saturated hues away from red and blue and from the distracting variant's yellow and green
(CLUTTER_HUES), so ``:distracting`` stays a test of colours the policy has not seen; the expert never
takes one, and grasping one is a wrong-order failure. The clutter blocks stay where they are for the whole
episode and are never restocked.

``clutter_near``: ``clutter`` with hues nearer the task's and the distracting variant's colours
(NEAR_CLUTTER_HUES: every gap at least 20° from red, yellow, green and blue, orange included), hard
negatives for the colour a block has; the same scenes as ``clutter`` for the same seed, other colours.

``clutter_orange``: ``clutter`` with one hard negative only, the orange gap between red and yellow
(ORANGE_CLUTTER_HUES, drawn one time in three): it brackets the unseen yellow as ``clutter_near`` does, and
keeps every clutter hue at least 40° from blue and from the purple side of red, as ``clutter`` does. Trained
on, it too stopped the unseen-colour grasps and swapped red and blue more often (RESULTS.md, 2026-12-24).

Layouts:
- default (and ``:distracting``, ``:endless``): a rack of 2 x 4 slots in front of the bin, 11 cm by 8.5 cm
  apart, as blocks are set out for sorting. The standard task's 3 red and 3 blue blocks take 6 of the 8
  slots at random (the distracting yellow and green ones the other 2); the rack moves (±1 cm) and
  turns (±0.06 rad) per scene, each block sits within ±6 mm and ±0.15 rad of its slot. Which slots hold
  which colour is what the policy reads; where a slot is varies little, as the panel of push_buttons.
  The endless variant restocks into the free slots.
- ``:patch``: the blocks anywhere in a 24 x 28 cm patch in front of the bin, at least 7.5 cm apart, each
  turned at most ±0.3 rad (±17°): the default layout of task version 3, which a 2-core CPU run did not
  learn (0.00 at the last stage; RESULTS.md 2026-12-15: the first approach did not read the layout).
- ``:scattered``: a 28 x 34 cm patch and any yaw within ±45° (the layout of the first landings), where the
  grasp flips between the two face pairs around ±45°; like the other tasks' scattered layouts it needs far
  more training than a 2-core CPU gives in 45 minutes, and stays for GPU-sized runs.
"""

from __future__ import annotations

import numpy as np

from sage_jax.sim.registry import endless_names, is_endless
from sage_jax.sim.tasks.base import Task, hue_colour, sample_positions

COLOURS = {
    "red": "0.85 0.14 0.12 1",
    "blue": "0.14 0.3 0.9 1",
    "yellow": "0.95 0.85 0.1 1",  # distracting variant only
    "green": "0.2 0.75 0.25 1",  # distracting variant only
    "clutter": "0.5 0.5 0.5 1",  # :clutter: drawn per scene (CLUTTER_HUES)
}
# :clutter: at most this many extra blocks, and the hues (degrees) their colours take: at least 40° from the
# task's red (2°) and blue (227°), which a 64-pixel view must not confuse with them, and at least 25° from
# the distracting variant's yellow (53°) and green (125°)
MAX_CLUTTER = 2
CLUTTER_HUES = ((78.0, 100.0), (151.0, 187.0), (268.0, 321.0))
# :clutter_near: hard negatives. Every gap that lies at least 20° from all four of red (2°), yellow (53°),
# green (125°) and blue (227°), each gap drawn as often as the others, and the narrow orange one between red
# and yellow twice as often: the 2026-12-22 :clutter run, whose hues leave that gap empty, read the unseen
# yellow as red
NEAR_CLUTTER_HUES = ((22.0, 32.0), (73.0, 105.0), (146.0, 207.0), (248.0, 341.0))
NEAR_CLUTTER_WEIGHTS = (2.0, 1.0, 1.0, 1.0)
# :clutter_orange: :clutter's hues and the orange gap of :clutter_near, the orange one time in three and
# :clutter's gaps by their widths otherwise: the 2026-12-24 :clutter_near run read yellow right and swapped
# red and blue, and this keeps the hard negative that yellow needs without the ones beside red and blue (its
# run swapped them no less often, so those hues are not what causes the swaps)
ORANGE_CLUTTER_HUES = (NEAR_CLUTTER_HUES[0], *CLUTTER_HUES)
_CLUTTER_WIDTHS = tuple(hi - lo for lo, hi in CLUTTER_HUES)
ORANGE_CLUTTER_WEIGHTS = (sum(_CLUTTER_WIDTHS) / 2, *_CLUTTER_WIDTHS)  # orange: half the others' weight, 1 in 3
# the variants with clutter blocks, and the hue ranges and weights their colours are drawn from (hue_colour;
# None: by the ranges' widths)
CLUTTER_COLOURS = {"clutter": (CLUTTER_HUES, None), "clutter_near": (NEAR_CLUTTER_HUES, NEAR_CLUTTER_WEIGHTS),
                   "clutter_orange": (ORANGE_CLUTTER_HUES, ORANGE_CLUTTER_WEIGHTS)}
HALF = 0.02  # block half size
GRIP_WIDTH = 2 * HALF
HIDDEN_Z = -0.5  # where blocks in the bin go (under the table)
BIN_HALF = 0.085  # outer half size
OPENING_HALF = 0.065
BIN_HEIGHT = 0.06
BLOCK_X = (-0.62, -0.38)
BLOCK_Y = (-0.22, 0.06)
BLOCK_YAW = 0.3
# the default rack: slot centres in the rack's frame (rows along x, columns along y), placed at RACK_CENTRE
RACK_CENTRE = (-0.53, -0.09)
RACK_ROWS = (-0.055, 0.055)
RACK_COLUMNS = (-0.1275, -0.0425, 0.0425, 0.1275)
RACK_JITTER = 0.01  # the rack's position (m, each axis)
RACK_YAW = 0.06  # the rack's yaw (rad)
SLOT_JITTER = 0.006  # a block's position in its slot (m, each axis)
SLOT_YAW = 0.15  # a block's yaw in its slot (rad)
SCATTERED_X = (-0.64, -0.36)
SCATTERED_Y = (-0.26, 0.08)
SCATTERED_YAW = np.pi / 4
ENDLESS_GOAL = 50
ENDLESS_MIN_EACH = 2


def rack_slots(rng: np.random.Generator) -> np.ndarray:
    """The 8 slot centres [8, 2] (base frame) of a rack placed and turned at random."""
    centre = np.asarray(RACK_CENTRE) + rng.uniform(-RACK_JITTER, RACK_JITTER, 2)
    yaw = rng.uniform(-RACK_YAW, RACK_YAW)
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([(x, y) for x in RACK_ROWS for y in RACK_COLUMNS])
    return centre + local @ np.array([[c, s], [-s, c]])


class SortBlocks(Task):
    name = "sort_blocks"
    stage_names = ("red_1", "blue_1", "red_2", "blue_2")
    version = 4  # 2: the tighter patch and yaw range became the default layout; 3: the expert retries a
    # missed grasp at once (it used to carry the empty gripper to the bin first); 4: the rack is the default
    # layout (version 3's is :patch)

    def __init__(self, variant):
        super().__init__(variant)
        self.endless = is_endless(self.name, variant)
        self.max_steps = 6000 if self.endless else 500
        self.goal = ENDLESS_GOAL  # endless: the placements that end a trial (set_goal)
        n = 4 if self.endless else 3
        self.blocks = [f"{c}_{i}" for c in ("red", "blue") for i in range(n)]
        if variant == "distracting":
            self.blocks += ["yellow_0", "green_0"]
        if variant in CLUTTER_COLOURS:
            self.blocks += [f"clutter_{i}" for i in range(MAX_CLUTTER)]
        self.grip_widths = {b: GRIP_WIDTH for b in self.blocks}
        self.layout = variant if variant in ("patch", "scattered") else "rack"
        scattered = variant == "scattered"
        self.block_x = SCATTERED_X if scattered else BLOCK_X
        self.block_y = SCATTERED_Y if scattered else BLOCK_Y
        self.block_yaw = SCATTERED_YAW if scattered else (SLOT_YAW if self.layout == "rack" else BLOCK_YAW)

    def set_goal(self, placements: int) -> None:
        """Endless variants: end an episode after ``placements`` correct placements (the protocol's 50 by default)."""
        if not self.endless:
            raise ValueError(f"placements={placements}: only the endless variants ({', '.join(endless_names())}) "
                             f"end after a number of placements, "
                             f"not sort_blocks{':' + self.variant if self.variant else ''}")
        if not 1 <= int(placements) <= ENDLESS_GOAL:
            raise ValueError(f"placements={placements}: expected 1..{ENDLESS_GOAL}")
        self.goal = int(placements)
        self.max_steps = min(6000, 150 * self.goal + 300)

    @staticmethod
    def colour(block: str) -> str:
        return block.split("_")[0]

    @property
    def expected_colour(self) -> str:
        return ("red", "blue")[self.completed % 2]

    @property
    def stage(self) -> int:
        return int(self.completed % 4) if self.endless else super().stage

    @property
    def stages_needed(self) -> int:
        # endless: its goal, which a demonstration cut after fewer placements (collect --placements) reaches first
        return self.goal if self.endless else super().stages_needed

    @property
    def done(self) -> bool:
        if self.endless:
            return self.failed or self.completed >= self.goal
        return super().done

    def objects_xml(self) -> str:
        out = [f"""
<body name="bin" mocap="true" pos="0 0 -1">
  <geom type="box" pos="{BIN_HALF - 0.005} 0 {BIN_HEIGHT / 2}" size="0.01 {BIN_HALF} {BIN_HEIGHT / 2}" rgba="0.55 0.55 0.5 1"/>
  <geom type="box" pos="{-BIN_HALF + 0.005} 0 {BIN_HEIGHT / 2}" size="0.01 {BIN_HALF} {BIN_HEIGHT / 2}" rgba="0.55 0.55 0.5 1"/>
  <geom type="box" pos="0 {BIN_HALF - 0.005} {BIN_HEIGHT / 2}" size="{BIN_HALF} 0.01 {BIN_HEIGHT / 2}" rgba="0.55 0.55 0.5 1"/>
  <geom type="box" pos="0 {-BIN_HALF + 0.005} {BIN_HEIGHT / 2}" size="{BIN_HALF} 0.01 {BIN_HEIGHT / 2}" rgba="0.55 0.55 0.5 1"/>
  <geom type="box" pos="0 0 {BIN_HEIGHT - 0.012}" size="{OPENING_HALF + 0.01} {OPENING_HALF + 0.01} 0.002" rgba="0.05 0.05 0.05 1"/>
</body>"""]
        for b in self.blocks:
            out.append(f'<body name="{b}" mocap="true" pos="0 0 {HIDDEN_Z}"><geom name="{b}_box" type="box" '
                       f'size="{HALF} {HALF} {HALF}" rgba="{COLOURS[self.colour(b)]}"/></body>')
        return "\n".join(out)

    # ------------------------------------------------------------------ episode
    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.bin_xy = np.array([-0.48, 0.2]) + rng.uniform(-0.02, 0.02, 2)
        self.env.set_body("bin", np.r_[self.bin_xy, 0.0])
        self.on_table: set[str] = set()
        self.correct_grasps = 0
        self.holding: str | None = None
        clutter = [b for b in self.blocks if self.colour(b) == "clutter"]
        initial = [b for b in self.blocks if b not in clutter and (not self.endless or int(b.split("_")[1]) < 3)]
        if self.layout == "rack":
            self.slots = rack_slots(rng)
            order = rng.permutation(len(self.slots))
            xy = self.slots[order[:len(initial)]]
            xy = xy + rng.uniform(-SLOT_JITTER, SLOT_JITTER, xy.shape)
        else:
            xy = sample_positions(rng, len(initial), 0.075, self.block_x, self.block_y)
        for b, p in zip(initial, xy):
            self._put_on_table(b, p, rng)
        if clutter:  # :clutter (a rack layout) draws after the endless variant's scene, which it keeps
            n = int(rng.integers(0, MAX_CLUTTER + 1))
            for b, slot in zip(clutter[:n], order[len(initial):]):
                hues, weights = CLUTTER_COLOURS[self.variant]
                self.env.set_rgba(f"{b}_box", hue_colour(rng, hues, weights=weights))
                self._put_on_table(b, self.slots[slot] + rng.uniform(-SLOT_JITTER, SLOT_JITTER, 2), rng)
        for b in self.blocks:
            if b not in self.on_table:
                self.env.set_body(b, [0.0, 0.0, HIDDEN_Z])

    def _put_on_table(self, b: str, xy, rng) -> None:
        self.env.set_body(b, [xy[0], xy[1], HALF], self.env.yaw_quat(rng.uniform(-self.block_yaw, self.block_yaw)))
        self.on_table.add(b)

    def table_blocks(self, colour: str | None = None) -> list[str]:
        return sorted(b for b in self.on_table if colour is None or self.colour(b) == colour)

    def graspable(self) -> dict[str, float]:
        return {b: GRIP_WIDTH for b in self.on_table}

    def in_bin(self, xy) -> bool:
        return bool(np.all(np.abs(np.asarray(xy)[:2] - self.bin_xy) < OPENING_HALF))

    # ------------------------------------------------------------------ events
    def on_grasp(self, b: str) -> None:
        self.on_table.discard(b)
        self.holding = b
        self.log("grasp", b)
        if self.done:
            return
        if self.colour(b) == self.expected_colour:
            self.correct_grasps += 1
        else:
            self.fail(f"grasped {b} while the next colour was {self.expected_colour}")

    def on_release(self, b: str) -> None:
        self.holding = None
        p = self.env.body_pos(b)
        if self.in_bin(p):
            self.env.set_body(b, [0.0, 0.0, HIDDEN_Z])
            self.log("place", b)
            if not self.done and self.colour(b) == self.expected_colour:
                self.complete_stage()
                if self.endless:
                    self._restock()
        else:  # drops onto the table where it is
            self.env.set_body(b, [p[0], p[1], HALF])
            self.on_table.add(b)
            self.log("drop", b)

    def free_slots(self, avoid) -> list[np.ndarray]:
        """The rack's slot centres (xy, in slot order) at least r from each centre c of ``avoid`` [(c, r)]."""
        return [s for s in self.slots if all(np.linalg.norm(s - c) >= r for c, r in avoid)]

    def _restock(self) -> None:
        tcp = self.env.tcp_matrix()[:3, 3]
        for colour in ("red", "blue"):
            spare = [b for b in self.blocks if self.colour(b) == colour and b not in self.on_table
                     and b != self.holding]
            while len(self.table_blocks(colour)) < ENDLESS_MIN_EACH and spare:
                b = spare.pop(0)
                avoid = [(self.env.body_pos(o)[:2], 0.075) for o in self.on_table] + [(tcp[:2], 0.1)]
                if self.layout == "rack":
                    free = self.free_slots(avoid)
                    if not free:  # every free slot is under the gripper: restock at the next placement
                        return
                    xy = free[int(self.rng.integers(len(free)))] + self.rng.uniform(-SLOT_JITTER, SLOT_JITTER, 2)
                else:
                    xy = sample_positions(self.rng, 1, 0.0, self.block_x, self.block_y, avoid=avoid)[0]
                self._put_on_table(b, xy, self.rng)
                self.log("restock", b)

    def info(self) -> dict:
        return {**super().info(), "correct_grasps": self.correct_grasps,
                "grasped": [w for k, w, _ in self.events if k == "grasp"]}
