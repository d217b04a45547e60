"""Near misses in the demonstrations (sage_jax.sim.perturb.NearMiss, collect --near_miss): presses, grasps
and dips that miss, which the expert then retries, while the recorded actions and stages stay the expert's."""

import numpy as np
import pytest

from sage_jax.sim import make_env, make_expert
from sage_jax.sim.perturb import NEAR_MISS, NearMiss
from sage_jax.sim.rollout import expert_episode
from sage_jax.sim.tasks import push_buttons as pb
from sage_jax.sim.tasks import wipe_dish as wd


def _run(env, seed, miss, steps, perturb=None):
    """An expert episode like rollout.expert_episode, with a given NearMiss; per step the recorded action,
    the executed one, the TCP after the step and the stage."""
    env.reset(seed=seed)
    expert = make_expert(env, seed=seed)
    rows = []
    for _ in range(steps):
        a = expert.act()
        executed = a.copy()
        executed[:3] += miss.offset(expert)
        stage = env.status()[0]
        res = env.step(executed)
        rows.append((a, executed, env.tcp_pose()[:3].copy(), stage))
        if res.done:
            break
    a, x, tcp, stage = (np.stack(c) for c in zip(*rows))
    return expert, a, x, tcp, stage


def _runs(w):
    """(start, end) of each run of zeros in w."""
    edges = np.diff(np.concatenate([[1.0], w, [1.0]]))
    return list(zip(np.flatnonzero(edges < 0), np.flatnonzero(edges > 0)))


def test_rate_zero_misses_nothing_and_bad_values_are_refused():
    env = make_env("push_buttons", image_size=32)
    miss = NearMiss(0.0, 1)
    _, a, x, _, _ = _run(env, 1, miss, 120)
    env.close()
    assert np.array_equal(a, x) and miss.misses == 0
    with pytest.raises(ValueError, match="probability per attempt"):
        NearMiss(1.5, 0)
    with pytest.raises(ValueError, match="tags.*'wave'"):
        NearMiss(0.5, 0, tags=("wave",))


def test_a_missed_press_dips_beside_the_cap_registers_nothing_and_is_retried():
    env = make_env("push_buttons", image_size=32)
    miss = NearMiss(1.0, 2)
    expert, a, x, tcp, stage = _run(env, 2, miss, 260)
    yellow = env.task.positions[pb.ORDER[0]][:2]
    assert env.task.events == [] and np.all(stage == 0)  # every press missed: no press, still stage 0
    presses = [t for t, _ in expert.events].count("press")  # the last miss may not have reached its press
    assert presses >= 2 and presses <= miss.misses <= presses + 1
    # each missed dip went to the press height, beside the cap (a press counts within CAP_RADIUS)
    low = tcp[:, 2] < pb.CAP_TOP - pb.PRESS_DEPTH
    dips = np.flatnonzero(low[1:] & ~low[:-1]) + 1
    assert len(dips) >= 2
    lo, hi = NEAR_MISS["press"][1]
    off = np.linalg.norm(tcp[low, :2] - yellow, axis=1)
    assert off.min() > pb.CAP_RADIUS and off.max() < hi + 0.01
    # while the recorded actions aim at the cap: the way back from the miss
    assert np.linalg.norm(a[low, :2] - yellow, axis=1).max() < 0.015  # aim jitter + action noise
    shift = np.linalg.norm(x[low, :2] - a[low, :2], axis=1)
    assert shift.min() >= lo - 1e-6 and shift.max() <= hi + 1e-6 and np.all(x[:, 2] == a[:, 2])
    env.close()


def test_a_missed_grasp_is_retried_at_once_not_carried_to_the_bin():
    env = make_env("sort_blocks", image_size=32)
    miss = NearMiss(1.0, 4)
    expert, a, x, tcp, stage = _run(env, 4, miss, 200)
    closes = [t for t, _ in expert.events].count("grasp")
    assert env.task.events == [] and closes >= 2 and closes <= miss.misses <= closes + 1
    # the empty gripper never went to the bin: the expert retried from above the blocks
    assert [t for t, _ in expert.events].count("release") == 0
    assert np.linalg.norm(tcp[:, :2] - env.task.bin_xy, axis=1).min() > 0.1
    env.close()


def test_a_missed_dip_stops_above_the_water_and_the_cloth_stays_dry():
    env = make_env("wipe_dish", image_size=32)
    miss = NearMiss(1.0, 0, tags=("dip",))
    expert, a, x, tcp, stage = _run(env, 0, miss, 300)
    kinds = [k for k, _, _ in env.task.events]
    assert kinds[:2] == ["grasp", "stage_completed"] and "wet" not in kinds and not env.task.wet
    assert [t for t, _ in expert.events].count("dip") >= 2 and np.all(stage <= 1)
    dipping = np.linalg.norm(tcp[:, :2] - env.task.xy["basin"], axis=1) < 0.03
    assert tcp[dipping, 2].min() > wd.WATER_Z  # the executed dip stops above the water line
    assert a[dipping, 2].min() < wd.WATER_Z  # the recorded one goes in
    env.close()


@pytest.mark.parametrize("task", ["push_buttons", "sort_blocks", "wipe_dish"])
def test_near_miss_episodes_still_succeed_and_record_their_misses(task):
    env = make_env(task, image_size=32)
    eps = [expert_episode(env, make_expert(env, seed=s), s, near_miss=0.5) for s in range(3)]
    env.close()
    assert all(ep["info"]["success"] for ep in eps)
    assert sum(ep["info"]["near_misses"] for ep in eps) >= 2 and eps[0]["info"]["near_miss"] == 0.5
    assert all(ep["info"]["disturbed_frames"] >= 3 * ep["info"]["near_misses"] for ep in eps)
    # each miss's attempt and rise is one run of action_weight 0 (what train.skip_missed_actions leaves out)
    for ep in eps:
        w = ep["action_weight"]
        assert w.shape == (len(ep["action"]),) and set(np.unique(w)) <= {0.0, 1.0}
        assert len(_runs(w)) == ep["info"]["near_misses"] and w[0] == 1 and w[-1] == 1


def test_the_weight_0_steps_of_a_missed_grasp_are_its_close_and_rise_not_the_held_grasps():
    env = make_env("sort_blocks", image_size=32)
    eps = [expert_episode(env, make_expert(env, seed=s), s, near_miss=0.5) for s in (5, 7)]
    env.close()
    assert all(ep["info"]["success"] for ep in eps)
    runs = 0
    for ep in eps:
        grip = ep["action"][:, 6]
        open_w, closed_w = grip.max(), grip.min()
        missed = _runs(ep["action_weight"])
        runs += len(missed)
        for a, _ in missed:
            # the run starts at the close itself: the recorded command is open just before it, closed at it
            assert grip[a - 1] > (open_w + closed_w) / 2 > grip[a]
        # every close of a grasp that held (the gripper stays shut) keeps weight 1 from its first step
        shut = grip < (open_w + closed_w) / 2
        close_steps = np.flatnonzero(shut[1:] & ~shut[:-1]) + 1
        held = [t for t in close_steps if ep["action_weight"][t] == 1]
        assert len(held) == len(close_steps) - len(missed) == 4  # the 4 placements
    assert runs >= 1
