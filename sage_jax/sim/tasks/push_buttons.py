"""push_buttons: press yellow, then pink, then blue (3 stages).

Buttons spring back and look the same before and after a press, so the scene alone does
not tell which stage the robot is in. Pressing any other button than the next one (a
repeated press, a skipped colour, the grey distractor) is a wrong-order failure.

Layouts:
- default (and ``:distracting``): the three buttons are mounted in a row on a panel, yellow, pink, blue,
  like a real button box; the panel's position (±4 cm), yaw (±11°) and button spacing (11–13 cm) vary per
  scene. The distracting variant adds a grey button somewhere else in view.
- ``:scattered``: each button anywhere in the view (the layout of the first landings, and of the runtime
  test fixture). Learning it from 150 demonstrations takes far more training than a 2-core CPU gives in
  45 minutes (best CPU run: 0.20 / 0.05 / 0.00, RESULTS.md); it stays for GPU-sized runs.
- ``:clutter``: a variant to train on, not to report. The panel of the default layout (the same panel for
  the same seed), plus 0-2 extra buttons of a random colour per scene, placed like the distracting grey
  one. Their colours are saturated hues away from the task's three (`clutter_colour`), never grey, so
  ``:distracting`` stays a test of a colour the policy has not seen. Pressing one is a wrong-order failure.
Either way the ambiguity is the same: after each press the arm returns to the survey pose, whose view is
the same before and after the press; only the stage says which button is next.
"""

from __future__ import annotations

import numpy as np

from sage_jax.sim.tasks.base import Task, hue_colour, sample_positions

COLOURS = {
    "yellow": "0.95 0.82 0.1 1",
    "pink": "0.98 0.45 0.7 1",
    "blue": "0.15 0.35 0.95 1",
    "grey": "0.5 0.5 0.5 1",  # distracting variant only
}
ORDER = ("yellow", "pink", "blue")
# :clutter: at most this many extra buttons, and the hues (degrees) their colours may take: at least 25°
# from the task's yellow (51°), blue (225°) and pink (332°); saturation and value keep them far from grey.
MAX_CLUTTER = 2
# how far an extra button (the distracting grey one, a :clutter one) stays from every other button (m)
EXTRA_CLEARANCE = 0.11
CLUTTER_HUES = ((357.0 - 360.0, 26.0), (76.0, 200.0), (250.0, 307.0))
CLUTTER_SATURATION = (0.6, 0.95)
CLUTTER_VALUE = (0.6, 0.95)
HOUSING_TOP = 0.03
CAP_HALF = 0.008
CAP_RADIUS = 0.024
CAP_TOP = HOUSING_TOP + 2 * CAP_HALF - 0.001  # rest height of the cap's top
TRAVEL = 0.012
PRESS_DEPTH = 0.008  # depression that counts as a press
REARM_DEPTH = 0.003
SPRING_SPEED = 0.08  # m/s return speed
# Where a press aims: 2 mm past the cap's stop at full travel, as a person presses a button firmly to the
# bottom (the arm is kinematic, the cap stops at full travel). The press counts at PRESS_DEPTH, 6 mm above:
# a learned policy's slightly shallow press still registers (with the target 1.5 mm above the stop, as
# before, one CPU-trained policy hovered 7.5 mm from a button's centre and 1 mm too high to count).
PRESS_TARGET = CAP_TOP - TRAVEL - 0.002
# Where buttons go: the table area the wrist camera sees, with a 15 % border, from the home pose (TCP near
# (-0.35, -0.10, 0.28)), where the expert returns between presses. A policy that sees only its last
# n_obs_steps frames can find the next button only if it is in view (the expert reads positions from state).
X_RANGE = (-0.62, -0.38)
Y_RANGE = (-0.28, 0.08)
# The panel (default layout): its centre, jitter and yaw range; buttons on its local y axis.
PANEL_CENTRE = (-0.50, -0.10)
PANEL_JITTER = 0.04
PANEL_YAW = 0.2
PANEL_SPACING = (0.11, 0.13)


class PushButtons(Task):
    name = "push_buttons"
    stage_names = ("press_yellow", "press_pink", "press_blue")
    version = 2  # 2: the button panel became the default layout
    max_steps = 400

    @property
    def buttons(self) -> tuple[str, ...]:
        """Every button the scene's model holds (a :clutter scene may leave some of its extra ones out)."""
        if self.variant == "clutter":
            return ORDER + tuple(f"clutter_{i}" for i in range(MAX_CLUTTER))
        return ORDER + (("grey",) if self.variant == "distracting" else ())

    def layout(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Button name -> xy (base frame) for a new scene."""
        if self.variant == "scattered":
            xy = sample_positions(rng, len(self.buttons), 0.13, x_range=X_RANGE, y_range=Y_RANGE)
            return dict(zip(self.buttons, xy))
        centre = np.asarray(PANEL_CENTRE) + rng.uniform(-PANEL_JITTER, PANEL_JITTER, 2)
        yaw = rng.uniform(-PANEL_YAW, PANEL_YAW)
        spacing = rng.uniform(*PANEL_SPACING)
        axis = np.array([-np.sin(yaw), np.cos(yaw)])  # the panel's local y axis
        out = {b: centre + (i - 1) * spacing * axis for i, b in enumerate(ORDER)}
        extra = self._extra_buttons(rng)
        if extra:  # anywhere in view, clear of the panel's buttons and of each other
            avoid = [(p, EXTRA_CLEARANCE) for p in out.values()]
            xy = sample_positions(rng, len(extra), EXTRA_CLEARANCE, x_range=X_RANGE, y_range=Y_RANGE, avoid=avoid)
            out.update(zip(extra, xy))
        return out

    def _extra_buttons(self, rng: np.random.Generator) -> list[str]:
        """The buttons a scene adds to the panel's: the distracting grey one, or 0-MAX_CLUTTER :clutter ones."""
        if self.variant == "distracting":
            return ["grey"]
        if self.variant == "clutter":
            return [f"clutter_{i}" for i in range(int(rng.integers(0, MAX_CLUTTER + 1)))]
        return []

    def objects_xml(self) -> str:
        out = []
        for b in self.buttons:
            rgba = COLOURS.get(b, "0.2 0.8 0.3 1")  # a :clutter cap's colour is drawn per scene
            out.append(f"""
<body name="button_{b}" mocap="true" pos="0 0 -1">
  <geom type="cylinder" pos="0 0 {HOUSING_TOP / 2}" size="0.036 {HOUSING_TOP / 2}" rgba="0.18 0.18 0.2 1"/>
</body>
<body name="cap_{b}" mocap="true" pos="0 0 -1">
  <geom name="cap_{b}" type="cylinder" size="{CAP_RADIUS} {CAP_HALF}" rgba="{rgba}"/>
</body>""")
        return "\n".join(out)

    def reset(self, rng: np.random.Generator) -> None:
        # positions holds the buttons in this scene; a :clutter button left out stays below the table
        self.positions = {b: np.array([p[0], p[1], 0.0]) for b, p in self.layout(rng).items()}
        self.depression = {b: 0.0 for b in self.positions}
        self.armed = {b: True for b in self.positions}
        for b in self.buttons:
            if b not in self.positions:
                self.env.set_body(f"button_{b}", [0.0, 0.0, -1.0])
                self.env.set_body(f"cap_{b}", [0.0, 0.0, -1.0])
        for b, p in self.positions.items():
            self.env.set_body(f"button_{b}", p)
            if b.startswith("clutter_"):
                self.env.set_rgba(f"cap_{b}", clutter_colour(rng))
        self._place_caps()

    def cap_top(self, b: str) -> float:
        return CAP_TOP - self.depression[b]

    def _place_caps(self) -> None:
        for b, p in self.positions.items():
            self.env.set_body(f"cap_{b}", p + [0, 0, self.cap_top(b) - CAP_HALF])

    def update(self, dt: float) -> None:
        tcp = self.env.tcp_matrix()[:3, 3]
        for b, p in self.positions.items():
            pushed = 0.0
            if np.hypot(*(tcp[:2] - p[:2])) < CAP_RADIUS:
                pushed = float(np.clip(CAP_TOP - tcp[2], 0.0, TRAVEL))
            # the spring returns the cap at a finite speed; a finger pushes it down at once
            self.depression[b] = max(pushed, self.depression[b] - SPRING_SPEED * dt)
            if self.armed[b] and self.depression[b] >= PRESS_DEPTH:
                self.armed[b] = False
                self._pressed(b)
            elif self.depression[b] <= REARM_DEPTH:
                self.armed[b] = True
        self._place_caps()

    def _pressed(self, b: str) -> None:
        self.log("press", b)
        if self.done:
            return
        expected = ORDER[self.completed]
        if b == expected:
            self.complete_stage()
        else:
            self.fail(f"pressed {b} while the next button was {expected}")

    def info(self) -> dict:
        return {**super().info(), "pressed": [w for k, w, _ in self.events if k == "press"]}


def clutter_colour(rng: np.random.Generator) -> np.ndarray:
    """An RGBA colour for a :clutter button: a hue from CLUTTER_HUES, saturation and value from
    CLUTTER_SATURATION and CLUTTER_VALUE (`hue_colour`)."""
    return hue_colour(rng, CLUTTER_HUES, CLUTTER_SATURATION, CLUTTER_VALUE)
