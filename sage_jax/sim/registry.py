"""Task names, variants and the factories behind `sage_jax.sim.make_env`."""

from __future__ import annotations

from sage_jax.sim.tasks.base import Task

# every task and its variants (None: the standard task); the one list of them
VARIANTS = {
    "push_buttons": (None, "distracting", "scattered", "clutter"),
    "sort_blocks": (None, "distracting", "endless", "patch", "scattered", "clutter", "clutter_near",
                    "clutter_orange"),
    "wipe_dish": (None, "distracting", "scattered"),
}
# per task, the variants that restock the table and count placements up to a goal (the endless protocol)
ENDLESS_VARIANTS = {"sort_blocks": ("endless", "clutter", "clutter_near", "clutter_orange")}


def is_endless(task: str, variant: str | None) -> bool:
    """Whether ``task:variant`` runs the endless protocol (push_buttons:clutter, say, does not)."""
    return variant in ENDLESS_VARIANTS.get(task, ())


def endless_names() -> list[str]:
    """Every ``task:variant`` name of an endless variant, e.g. for the messages of flags that need one."""
    return [f"{t}:{v}" for t, vs in ENDLESS_VARIANTS.items() for v in vs]


def list_tasks() -> list[str]:
    """Every valid ``task[:variant]`` name."""
    return [t if v is None else f"{t}:{v}" for t, vs in VARIANTS.items() for v in vs]


def parse_task(name: str) -> tuple[str, str | None]:
    """``"push_buttons:distracting"`` -> ``("push_buttons", "distracting")``; unknown names raise ValueError."""
    task, _, variant = str(name).partition(":")
    return task, check_task(task, variant or None)


def check_task(task: str, variant: str | None) -> str | None:
    if task not in VARIANTS:
        raise ValueError(f"unknown task {task!r}; valid tasks: {', '.join(list_tasks())}")
    if variant not in VARIANTS[task]:
        valid = ", ".join(v for v in VARIANTS[task] if v is not None)
        raise ValueError(f"unknown variant {variant!r} for task {task!r}; valid variants: {valid} "
                         f"(valid names: {', '.join(list_tasks())})")
    return variant


def make_task(task: str, variant: str | None) -> Task:
    check_task(task, variant)
    if task == "push_buttons":
        from sage_jax.sim.tasks.push_buttons import PushButtons
        return PushButtons(variant)
    if task == "sort_blocks":
        from sage_jax.sim.tasks.sort_blocks import SortBlocks
        return SortBlocks(variant)
    from sage_jax.sim.tasks.wipe_dish import WipeDish
    return WipeDish(variant)
