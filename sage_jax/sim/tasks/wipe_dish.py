"""wipe_dish: grab the cloth, dip it in the water basin, wipe the stained dish (3 stages).

A wet cloth looks exactly like a dry one (wetness is never rendered), so above the basin
the views before and after dipping are the same. Touching the dish with a dry cloth is a
wrong-order failure. The stain fades as it is wiped.

Layouts:
- default (and ``:distracting``): a fixed arrangement, as at a sink: the cloth to the right, the basin
  behind, the dish to the left, all in the wrist view of the home pose. The arrangement as a whole moves
  (±3 cm) and turns (±0.15 rad) per scene, and each object moves ±1 cm in it.
- ``:scattered``: basin, dish and cloth anywhere, well apart (the layout of the first landings). From the
  cloth's hover the basin is then often out of view, and learning it takes more than a CPU run (see
  push_buttons' layouts); it stays for GPU-sized runs.
"""

from __future__ import annotations

import numpy as np

from sage_jax.sim.tasks.base import Task, sample_positions

CLOTH_HALF = (0.032, 0.026, 0.012)
CLOTH_GRIP = 0.03
BASIN_HALF = 0.085
BASIN_HEIGHT = 0.07
WATER_Z = 0.045
DISH_RADIUS = 0.085
DISH_TOP = 0.012
STAIN_RADIUS = 0.05
WIPE_LENGTH = 0.3  # metres of cloth travel over the dish to clean it
DISTRACTORS = {"yellow": "0.95 0.85 0.1 1", "green": "0.2 0.75 0.25 1"}
# The default arrangement (base frame xy of each object at zero jitter) and its jitter.
ARRANGEMENT = {"cloth": (-0.40, -0.24), "basin": (-0.58, -0.10), "dish": (-0.40, 0.04)}
ARRANGEMENT_SHIFT = 0.03
ARRANGEMENT_YAW = 0.15
OBJECT_JITTER = 0.01


class WipeDish(Task):
    name = "wipe_dish"
    stage_names = ("grab_cloth", "dip_cloth", "wipe_dish")
    max_steps = 450
    version = 2  # 2: the fixed arrangement became the default layout
    grip_widths = {"cloth": CLOTH_GRIP}

    def objects_xml(self) -> str:
        w = "0.6 0.62 0.66 1"
        wall = BASIN_HALF - 0.006
        out = [f"""
<body name="cloth" mocap="true" pos="0 0 -1">
  <geom type="box" size="{CLOTH_HALF[0]} {CLOTH_HALF[1]} {CLOTH_HALF[2]}" rgba="0.62 0.3 0.72 1"/>
  <geom type="box" pos="0 0 {CLOTH_HALF[2]}" size="{CLOTH_HALF[0] * 0.8:.4f} {CLOTH_HALF[1] * 0.8:.4f} 0.0015" rgba="0.7 0.38 0.8 1"/>
</body>
<body name="basin" mocap="true" pos="0 0 -1">
  <geom type="box" pos="0 0 0.003" size="{BASIN_HALF} {BASIN_HALF} 0.003" rgba="{w}"/>
  <geom type="box" pos="{wall} 0 {BASIN_HEIGHT / 2}" size="0.006 {BASIN_HALF} {BASIN_HEIGHT / 2}" rgba="{w}"/>
  <geom type="box" pos="{-wall} 0 {BASIN_HEIGHT / 2}" size="0.006 {BASIN_HALF} {BASIN_HEIGHT / 2}" rgba="{w}"/>
  <geom type="box" pos="0 {wall} {BASIN_HEIGHT / 2}" size="{BASIN_HALF} 0.006 {BASIN_HEIGHT / 2}" rgba="{w}"/>
  <geom type="box" pos="0 {-wall} {BASIN_HEIGHT / 2}" size="{BASIN_HALF} 0.006 {BASIN_HEIGHT / 2}" rgba="{w}"/>
  <geom type="box" pos="0 0 {WATER_Z}" size="{wall - 0.006:.4f} {wall - 0.006:.4f} 0.001" rgba="0.35 0.6 0.85 0.75"/>
</body>
<body name="dish" mocap="true" pos="0 0 -1">
  <geom type="cylinder" pos="0 0 {DISH_TOP / 2}" size="{DISH_RADIUS} {DISH_TOP / 2}" rgba="0.95 0.95 0.93 1"/>
  <geom name="stain" type="cylinder" pos="0 0 {DISH_TOP + 0.0006}" size="{STAIN_RADIUS} 0.0006" rgba="0.45 0.3 0.12 1"/>
</body>"""]
        if self.variant == "distracting":
            for c, rgba in DISTRACTORS.items():
                out.append(f'<body name="distractor_{c}" mocap="true" pos="0 0 -1">'
                           f'<geom type="box" size="0.02 0.02 0.02" rgba="{rgba}"/></body>')
        return "\n".join(out)

    def reset(self, rng: np.random.Generator) -> None:
        # basin, dish and cloth in a random arrangement, well apart
        names = ["basin", "dish", "cloth"] + ([f"distractor_{c}" for c in DISTRACTORS]
                                              if self.variant == "distracting" else [])
        if self.variant == "scattered":
            xy = sample_positions(rng, 3, 0.21, x_range=(-0.62, -0.36), y_range=(-0.24, 0.24))
        else:
            xy = self.arrangement(rng)
        extra = []
        if len(names) > 3:
            extra = list(sample_positions(rng, len(names) - 3, 0.06, x_range=(-0.64, -0.34), y_range=(-0.26, 0.26),
                                          avoid=[(p, 0.14) for p in xy]))
        self.xy = dict(zip(names, list(xy) + extra))
        self.env.set_body("basin", np.r_[self.xy["basin"], 0.0])
        self.env.set_body("dish", np.r_[self.xy["dish"], 0.0])
        self.env.set_body("cloth", np.r_[self.xy["cloth"], CLOTH_HALF[2]],
                          self.env.yaw_quat(rng.uniform(-0.4, 0.4)))
        for n in names[3:]:
            self.env.set_body(n, np.r_[self.xy[n], 0.02], self.env.yaw_quat(rng.uniform(-0.7, 0.7)))
        self.wet = False
        self.held = False
        self.wiped = 0.0
        self._last_xy: np.ndarray | None = None
        self._set_stain()

    @staticmethod
    def arrangement(rng: np.random.Generator) -> np.ndarray:
        """[3, 2] xy of basin, dish and cloth: the default arrangement moved, turned and jittered."""
        base = np.array([ARRANGEMENT[n] for n in ("basin", "dish", "cloth")])
        centre = base.mean(0)
        a = rng.uniform(-ARRANGEMENT_YAW, ARRANGEMENT_YAW)
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        shift = rng.uniform(-ARRANGEMENT_SHIFT, ARRANGEMENT_SHIFT, 2)
        return centre + shift + (base - centre) @ rot.T + rng.uniform(-OBJECT_JITTER, OBJECT_JITTER, (3, 2))

    def graspable(self) -> dict[str, float]:
        return {} if self.held else {"cloth": CLOTH_GRIP}

    def on_grasp(self, name: str) -> None:
        self.held = True
        self.log("grasp", name)
        if self.completed == 0:
            self.complete_stage()

    def on_release(self, name: str) -> None:
        self.held = False
        p = self.env.body_pos("cloth")
        self.env.set_body("cloth", [p[0], p[1], CLOTH_HALF[2]])
        self.log("release", name)

    def _set_stain(self) -> None:
        progress = min(self.wiped / WIPE_LENGTH, 1.0)
        self.env.set_rgba("stain", [0.45, 0.3, 0.12, 1.0 - 0.9 * progress])

    def update(self, dt: float) -> None:
        if not self.held or self.done:
            self._last_xy = None
            return
        p = self.env.body_pos("cloth")
        in_basin = np.all(np.abs(p[:2] - self.xy["basin"]) < BASIN_HALF - 0.015)
        if in_basin and p[2] < WATER_Z and not self.wet:
            self.wet = True
            self.log("wet", "cloth")
            if self.completed == 1:
                self.complete_stage()
        bottom = p[2] - CLOTH_HALF[2]
        on_dish = np.linalg.norm(p[:2] - self.xy["dish"]) < DISH_RADIUS and bottom < DISH_TOP + 0.006
        if on_dish:
            if not self.wet or self.completed < 2:
                self.fail("touched the dish with a dry cloth")
                return
            if self._last_xy is not None:
                self.wiped += float(np.linalg.norm(p[:2] - self._last_xy))
                self._set_stain()
            self._last_xy = p[:2].copy()
            if self.wiped >= WIPE_LENGTH:
                self.complete_stage()
        else:
            self._last_xy = None

    def info(self) -> dict:
        return {**super().info(), "wet": self.wet, "wiped": round(self.wiped / WIPE_LENGTH, 3)}
