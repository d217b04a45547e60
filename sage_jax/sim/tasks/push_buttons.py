"""push_buttons: press yellow, then pink, then blue (3 stages).

Buttons spring back and look the same before and after a press, so the scene alone does
not tell which stage the robot is in. Pressing any other button than the next one (a
repeated press, a skipped colour, the grey distractor) is a wrong-order failure.
"""

from __future__ import annotations

import numpy as np

from sage_jax.sim.tasks.base import Task, sample_positions

COLOURS = {
    "yellow": "0.95 0.82 0.1 1",
    "pink": "0.98 0.45 0.7 1",
    "blue": "0.15 0.35 0.95 1",
    "grey": "0.5 0.5 0.5 1",  # distracting variant only
}
ORDER = ("yellow", "pink", "blue")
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


class PushButtons(Task):
    name = "push_buttons"
    stage_names = ("press_yellow", "press_pink", "press_blue")
    max_steps = 400

    @property
    def buttons(self) -> tuple[str, ...]:
        return ORDER + (("grey",) if self.variant == "distracting" else ())

    def objects_xml(self) -> str:
        out = []
        for b in self.buttons:
            out.append(f"""
<body name="button_{b}" mocap="true" pos="0 0 -1">
  <geom type="cylinder" pos="0 0 {HOUSING_TOP / 2}" size="0.036 {HOUSING_TOP / 2}" rgba="0.18 0.18 0.2 1"/>
</body>
<body name="cap_{b}" mocap="true" pos="0 0 -1">
  <geom name="cap_{b}" type="cylinder" size="{CAP_RADIUS} {CAP_HALF}" rgba="{COLOURS[b]}"/>
</body>""")
        return "\n".join(out)

    def reset(self, rng: np.random.Generator) -> None:
        xy = sample_positions(rng, len(self.buttons), 0.13, x_range=X_RANGE, y_range=Y_RANGE)
        self.positions = {b: np.array([p[0], p[1], 0.0]) for b, p in zip(self.buttons, xy)}
        self.depression = {b: 0.0 for b in self.buttons}
        self.armed = {b: True for b in self.buttons}
        for b, p in self.positions.items():
            self.env.set_body(f"button_{b}", p)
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
