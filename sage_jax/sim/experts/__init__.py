"""Scripted experts, one per task, that make the demonstrations."""

from __future__ import annotations


def make_expert(env, seed: int = 0, boundary: str = "post_placement"):
    task = env.spec.task
    if task == "push_buttons":
        from sage_jax.sim.experts.push_buttons import PushButtonsExpert as cls
    elif task == "sort_blocks":
        from sage_jax.sim.experts.sort_blocks import SortBlocksExpert as cls
    elif task == "wipe_dish":
        from sage_jax.sim.experts.wipe_dish import WipeDishExpert as cls
    else:
        raise ValueError(f"no scripted expert for task {task!r}")
    return cls(env, seed=seed, boundary=boundary)
