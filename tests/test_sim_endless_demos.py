"""Endless sort_blocks demonstrations cut after N placements (collect --placements): they show the stage
wrapping from blue_2 back to red_1, which the standard task's 4-placement episodes never do."""

import numpy as np
import pytest

from sage_jax.data.dataset import Dataset
from sage_jax.sim import make_env, make_expert
from sage_jax.sim.collect_lib import collect
from sage_jax.sim.rollout import expert_episode


@pytest.mark.parametrize("task", ["sort_blocks:endless", "sort_blocks:clutter", "sort_blocks:clutter_near"])
def test_an_endless_demonstration_ends_after_its_placements_and_shows_the_wrap(task):
    env = make_env(task, image_size=32)
    try:
        env.task.set_goal(5)
        ep = expert_episode(env, make_expert(env, seed=1), 1)
        if task != "sort_blocks:endless":  # seed 1 sets out one clutter block, which the expert leaves alone
            assert env.task.table_blocks() and "clutter_0" in env.task.on_table
        assert ep["info"]["success"] and env.task.completed == 5 and not env.task.failed
        places = [s for k, _, s in env.task.events if k == "place"]
        assert len(places) == 5 and ep["info"]["steps"] <= places[-1] + 1  # it ends at the 5th placement
        stage = ep["stage"]
        changes = [(int(stage[i]), int(stage[i + 1])) for i in np.flatnonzero(np.diff(stage))]
        assert changes == [(0, 1), (1, 2), (2, 3), (3, 0)]  # the wrap from blue_2 to red_1, then red_1 again
        grasped = env.task.info()["grasped"]
        assert [env.task.colour(b) for b in grasped] == ["red", "blue", "red", "blue", "red"]
    finally:
        env.close()


def test_only_the_endless_variant_takes_a_number_of_placements():
    env = make_env("sort_blocks", image_size=32)
    try:
        with pytest.raises(ValueError, match="only the endless variants .sort_blocks:endless, sort_blocks:clutter"):
            env.task.set_goal(6)
    finally:
        env.close()
    env = make_env("sort_blocks:endless", image_size=32)
    try:
        with pytest.raises(ValueError, match="placements=0: expected 1..50"):
            env.task.set_goal(0)
        assert env.task.goal == 50  # unchanged by the refused call
    finally:
        env.close()


def test_collect_records_the_placements_and_keeps_them(tmp_path):
    quiet = dict(workers=1, image_size=32, log=lambda m: None)
    with pytest.raises(ValueError, match="--placements is for sort_blocks:endless"):
        collect("sort_blocks", 1, tmp_path / "std", placements=6, **quiet)
    with pytest.raises(ValueError, match="--placements is for sort_blocks:endless"):
        collect("push_buttons", 1, tmp_path / "pb", placements=6, **quiet)
    assert not (tmp_path / "std").exists() and not (tmp_path / "pb").exists()  # refused before anything is written
    out = tmp_path / "ds"
    collect("sort_blocks:endless", 1, out, placements=2, **quiet)
    ds = Dataset.open(out)
    ds.validate()
    meta = ds.manifest["metadata"]
    assert meta["variant"] == "endless" and meta["placements"] == 2
    ep = ds.load_episode(0)
    assert ep.info["success"] and ep.info["stages_completed"] == 2
    with pytest.raises(ValueError, match="placements=2, not 3.*--placements"):
        collect("sort_blocks:endless", 2, out, placements=3, **quiet)
    assert len(Dataset.open(out)) == 1
