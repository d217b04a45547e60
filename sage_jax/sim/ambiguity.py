"""Views at the ambiguous moments of each task, for the ambiguity test (issue 3, "the ambiguity is real").

Each function returns two wrist views from *different* stages at the same arm pose, plus a
contrast view (a genuinely different scene content) so a bound on pixel differences can be
read against a scale:

- `button_views`: above the yellow button before the press (stage press_yellow) and after
  it has sprung back (stage press_pink);
- `cloth_views`: holding the cloth above the basin before the dip (dry, stage dip_cloth)
  and after it (wet, stage wipe_dish);
- `grasp_views`: the pre-grasp view of a red block at stage red_1 and, after one red and
  one blue block went into the bin, at stage red_2 (the bin hides what it holds);
- `expert_grasp_views`: from a whole expert episode, the views at each grasp command.
"""

from __future__ import annotations

import numpy as np

from sage_jax.sim import make_env, make_expert
from sage_jax.sim import ur5_kinematics as kin
from sage_jax.sim.experts.base import CLOSED, OPEN, R_DOWN

DOWN = kin.canonical_rotvec(R_DOWN)


def mean_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute difference of two uint8 images, in grey levels (0..255)."""
    return float(np.abs(a.astype(np.float32) - b.astype(np.float32)).mean())


def _hold(env, xyz, width: float, steps: int = 25) -> dict:
    res = None
    for _ in range(steps):
        res = env.step(np.r_[xyz, DOWN, width])
    return res.obs["rgb"]["camera0"]


def button_views(seed: int = 0, image_size: int = 96) -> dict:
    from sage_jax.sim.tasks import push_buttons as pb

    env = make_env("push_buttons", seed=seed, image_size=image_size)
    env.reset(seed=seed)
    p = env.task.positions["yellow"]
    hover = np.r_[p[:2], 0.10]
    before = _hold(env, hover, CLOSED, 30)
    stage_before = env.status()[0]
    _hold(env, np.r_[p[:2], pb.PRESS_TARGET], CLOSED, 15)
    after = _hold(env, hover, CLOSED, 30)
    stage_after = env.status()[0]
    q = env.task.positions["pink"]
    contrast = _hold(env, np.r_[q[:2], 0.10], CLOSED, 30)
    env.close()
    return {"a": before, "b": after, "stage_a": stage_before, "stage_b": stage_after, "contrast": contrast}


def cloth_views(seed: int = 0, image_size: int = 96) -> dict:
    from sage_jax.sim.tasks import wipe_dish as wd

    env = make_env("wipe_dish", seed=seed, image_size=image_size)
    env.reset(seed=seed)
    c = env.body_pos("cloth")
    _hold(env, np.r_[c[:2], 0.10], OPEN, 30)
    _hold(env, np.r_[c[:2], wd.CLOTH_HALF[2]], OPEN, 15)
    _hold(env, np.r_[c[:2], wd.CLOTH_HALF[2]], CLOSED, 8)
    b = env.task.xy["basin"]
    hover = np.r_[b, 0.15]
    dry = _hold(env, hover, CLOSED, 40)
    stage_dry = env.status()[0]
    _hold(env, np.r_[b, wd.WATER_Z - 0.02], CLOSED, 20)
    wet = _hold(env, hover, CLOSED, 30)
    stage_wet = env.status()[0]
    d = env.task.xy["dish"]
    contrast = _hold(env, np.r_[d, 0.15], CLOSED, 30)
    out = {"a": dry, "b": wet, "stage_a": stage_dry, "stage_b": stage_wet, "contrast": contrast,
           "wet": bool(env.task.wet), "held": bool(env.task.held)}
    env.close()
    return out


def grasp_views(seed: int = 0, image_size: int = 96) -> dict:
    from sage_jax.sim.tasks import sort_blocks as sb

    env = make_env("sort_blocks", seed=seed, image_size=image_size)
    env.reset(seed=seed)
    task = env.task
    reds, blues = task.table_blocks("red"), task.table_blocks("blue")
    target = reds[0]
    p = env.body_pos(target)
    pose = np.r_[p[:2], sb.HALF]
    _hold(env, np.r_[p[:2], 0.12], OPEN, 30)
    first = _hold(env, pose, OPEN, 20)
    stage_first = env.status()[0]
    # history that the scene does not show: one red and one blue block went into the bin
    far = lambda names: max(names, key=lambda n: np.linalg.norm(env.body_pos(n)[:2] - p[:2]))  # noqa: E731
    for b in (far(reds[1:]), far(blues)):
        task.on_table.discard(b)
        env.set_body(b, [0.0, 0.0, sb.HIDDEN_Z])
        task.complete_stage()
    second = _hold(env, pose, OPEN, 3)
    stage_second = env.status()[0]
    q = env.body_pos(blues[0] if blues[0] in task.on_table else task.table_blocks("blue")[0])
    _hold(env, np.r_[p[:2], 0.12], OPEN, 15)
    _hold(env, np.r_[q[:2], 0.12], OPEN, 30)
    contrast = _hold(env, np.r_[q[:2], sb.HALF], OPEN, 20)
    env.close()
    return {"a": first, "b": second, "stage_a": stage_first, "stage_b": stage_second, "contrast": contrast}


def expert_grasp_views(seed: int = 0, image_size: int = 96) -> list[tuple[int, np.ndarray]]:
    """(stage, view) at each grasp command of one sort_blocks expert episode."""
    env = make_env("sort_blocks", seed=seed, image_size=image_size)
    expert = make_expert(env, seed=seed)
    obs = env.reset(seed=seed)
    frames, stages = [], []
    for _ in range(env.task.max_steps):
        a = expert.act(obs)
        frames.append(obs["rgb"]["camera0"])
        stages.append(env.status()[0])
        res = env.step(a)
        obs = res.obs
        if res.done:
            break
    env.close()
    return [(stages[s], frames[s]) for tag, s in expert.events if tag == "grasp"]
