"""Scripted experts succeed (the 100-seed check is launch/check_experts.py) and label both boundaries."""

import numpy as np
import pytest

from sage_jax.sim import make_env, make_expert
from sage_jax.sim.collect_lib import episode_seed
from sage_jax.sim.rollout import expert_episode

SEEDS = 10


@pytest.mark.parametrize("task", ["push_buttons", "sort_blocks", "wipe_dish"])
def test_expert_succeeds_on_ten_seeds(task):
    env = make_env(task, image_size=48)
    results = [expert_episode(env, make_expert(env, seed=episode_seed(0, i)), episode_seed(0, i))
               for i in range(SEEDS)]
    assert sum(r["info"]["success"] for r in results) == SEEDS
    for r in results:  # labels: in order, non-decreasing, all stages present
        s = r["stage"]
        assert s[0] == 0 and np.all(np.diff(s) >= 0) and s[-1] == env.spec.num_stages - 1
    env.close()


@pytest.mark.parametrize("task", ["push_buttons:distracting", "sort_blocks:distracting", "wipe_dish:distracting"])
def test_expert_succeeds_on_distracting_variant(task):
    env = make_env(task, image_size=48)
    r = expert_episode(env, make_expert(env, seed=1), 11)
    assert r["info"]["success"], r["info"]
    env.close()


def test_expert_ignores_the_clutter_buttons():
    # push_buttons:clutter, on the first seeds with one and with two extra buttons (seeds 2 and 5)
    env = make_env("push_buttons:clutter", image_size=48)
    for seed, n in ((2, 1), (5, 2)):
        r = expert_episode(env, make_expert(env, seed=seed), seed)
        assert sum(b.startswith("clutter_") for b in env.task.positions) == n
        assert r["info"]["success"], r["info"]
    env.close()


@pytest.mark.parametrize("task", ["sort_blocks:clutter", "sort_blocks:clutter_near"])
def test_expert_leaves_the_clutter_blocks_alone(task):
    # sort_blocks:clutter(_near), on a seed with two clutter blocks (seed 4): four placements, none of a clutter block
    env = make_env(task, image_size=48)
    env.task.set_goal(4)
    r = expert_episode(env, make_expert(env, seed=4), 4)
    assert r["info"]["success"], r["info"]
    assert {b for b in env.task.on_table if b.startswith("clutter_")} == {"clutter_0", "clutter_1"}
    assert all(not b.startswith("clutter_") for b in env.task.info()["grasped"])
    env.close()


def test_push_buttons_episode_length():
    env = make_env("push_buttons", image_size=48)
    steps = [expert_episode(env, make_expert(env, seed=s), s)["info"]["steps"] for s in range(3)]
    assert all(70 <= n <= 220 for n in steps), steps


def test_sort_blocks_pre_grasp_boundary_is_earlier_than_post_placement():
    env = make_env("sort_blocks", image_size=48)
    post = expert_episode(env, make_expert(env, seed=4, boundary="post_placement"), 4)
    pre = expert_episode(env, make_expert(env, seed=4, boundary="pre_grasp"), 4)
    assert np.array_equal(post["action"], pre["action"])  # same motion, different labels
    for k in range(1, 4):
        # stage k starts at the grasp of block k under pre_grasp, at the drop of block k-1 under post_placement
        assert np.argmax(pre["stage"] == k) > np.argmax(post["stage"] == k)
    with pytest.raises(ValueError, match="pre_grasp"):
        make_expert(make_env("push_buttons", image_size=48), boundary="pre_grasp")


def test_endless_restocks_and_counts(monkeypatch):
    from sage_jax.sim.tasks import sort_blocks as sb
    monkeypatch.setattr(sb, "ENDLESS_GOAL", 6)
    env = make_env("sort_blocks:endless", image_size=48)
    r = expert_episode(env, make_expert(env, seed=0), 0)
    assert env.task.completed == 6 and env.task.correct_grasps == 6 and not env.task.failed
    assert any(k == "restock" for k, _, _ in env.task.events)
    assert len(env.task.table_blocks("red")) >= 2 and len(env.task.table_blocks("blue")) >= 2
    for b in env.task.on_table:  # restocked into the rack's free slots
        assert np.abs(env.task.slots - env.body_pos(b)[:2]).max(axis=1).min() <= sb.SLOT_JITTER + 1e-9, b
    assert set(np.unique(r["stage"])) == {0, 1, 2, 3}


def test_sort_blocks_expert_works_the_rack_from_the_bin_end():
    # each grasp takes the block of the next colour nearest the bin (patch layout: mostly the nearest to the arm)
    env = make_env("sort_blocks", image_size=32)
    try:
        for seed in range(3):
            env.reset(seed=seed)
            expert = make_expert(env, seed=seed)
            for _ in range(env.task.max_steps):
                task = env.task
                before = {b: env.body_pos(b)[:2].copy() for b in task.table_blocks(task.expected_colour)}
                n_grasps = sum(k == "grasp" for k, _, _ in task.events)
                res = env.step(expert.act())
                grasps = [w for k, w, _ in task.events if k == "grasp"]
                if len(grasps) > n_grasps:
                    nearest = min(before, key=lambda b: np.linalg.norm(before[b] - task.bin_xy))
                    assert grasps[-1] == nearest, (seed, grasps)
                if res.done:
                    break
            assert env.task.completed == 4
    finally:
        env.close()
