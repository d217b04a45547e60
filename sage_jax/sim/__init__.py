"""Simulated multi-stage tasks with state ambiguity (DESIGN §6); the only package that imports MuJoCo.

    from sage_jax.sim import make_env, make_expert, list_tasks, parse_task
    env = make_env("push_buttons", variant=None, seed=0, image_size=96)
    expert = make_expert(env, seed=0)
    obs = env.reset(seed=0)
    res = env.step(expert.act(obs))

Tasks (DESIGN §6), each with ground-truth stages and a wrong-order failure that ends the trial:

- ``push_buttons`` press_yellow -> press_pink -> press_blue; buttons spring back and look the
  same pressed and unpressed (``:distracting`` adds a grey button);
- ``sort_blocks`` red_1 -> blue_1 -> red_2 -> blue_2 into a bin that hides what it holds
  (``:distracting`` adds yellow and green blocks; ``:endless`` restocks, up to 50 grasps;
  ``:clutter``, ``:clutter_near`` and ``:clutter_orange``, to train on, are ``:endless`` with blocks of
  other colours);
- ``wipe_dish`` grab_cloth -> dip_cloth -> wipe_dish; wet cloth looks like dry
  (``:distracting`` adds yellow and green blocks).

The arm is kinematic (TCP targets tracked at capped speed through UR5 DH IK), objects are
mocap bodies moved by the task logic, grasping attaches the object when the closing
fingers reach it; MuJoCo computes poses and renders the wrist camera at the control rate.
Importing this package is cheap: MuJoCo loads on the first `make_env`.
"""

from __future__ import annotations

import os

# Offscreen rendering (Mesa EGL); must be set before MuJoCo is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")

from sage_jax.sim.registry import VARIANTS, list_tasks, parse_task


def make_env(task: str, variant: str | None = None, seed: int = 0, image_size: int = 96):
    """A `sage_jax.sim.env.SimEnv`; ``task`` may also be ``"task:variant"``."""
    from sage_jax.sim.env import SimEnv
    from sage_jax.sim.registry import make_task

    if ":" in task:
        if variant is not None:
            raise ValueError(f"make_env: variant given twice ({task!r} and variant={variant!r})")
        task, variant = parse_task(task)
    return SimEnv(make_task(task, variant), seed=seed, image_size=image_size)


def make_expert(env, seed: int = 0, boundary: str = "post_placement"):
    """The task's scripted expert (`sage_jax.sim.experts`)."""
    from sage_jax.sim.experts import make_expert as _make

    return _make(env, seed=seed, boundary=boundary)


__all__ = ["VARIANTS", "list_tasks", "make_env", "make_expert", "parse_task"]
