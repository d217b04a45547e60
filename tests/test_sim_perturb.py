"""DART-style disturbances of the expert's executed actions (sage_jax.sim.perturb, collect --perturb)."""

import numpy as np
import pytest

from sage_jax.sim import make_env, make_expert
from sage_jax.sim.perturb import ActionPerturbation
from sage_jax.sim.rollout import expert_episode


def _offsets(scale, seed, n=2000, rate=0.04):
    p = ActionPerturbation(scale, seed, rate)
    return np.stack([p.offset() for _ in range(n)])


def test_offsets_are_bounded_planar_events_drawn_from_the_seed():
    off = _offsets(0.03, seed=5)
    length = np.linalg.norm(off, axis=1)
    assert np.all(off[:, 2] == 0) and length.max() <= 0.03 + 1e-12
    assert np.array_equal(off, _offsets(0.03, seed=5)) and not np.array_equal(off, _offsets(0.03, seed=6))
    moving = length > 0
    assert 0.1 < moving.mean() < 0.5  # events of 3-11 steps starting at 4 % of the idle steps
    # each event builds up over at least 3 steps before it reaches its full length, and ends at once
    starts = np.flatnonzero(moving[1:] & ~moving[:-1]) + 1
    assert len(starts) > 20
    for i in starts:
        assert length[i] < length[i + 2] + 1e-12 and length[i] <= length[i + 1] + 1e-12
    ends = np.flatnonzero(moving[:-1] & ~moving[1:])
    assert np.all(length[ends] >= 0.4 * 0.03 - 1e-12)  # released from its full length, not faded out


def test_zero_scale_disturbs_nothing_and_bad_values_are_refused():
    assert not np.any(_offsets(0.0, seed=1))
    a = np.arange(7, dtype=np.float32)
    assert np.array_equal(ActionPerturbation(0.0, 1).apply(a), a)
    with pytest.raises(ValueError, match="scale must be >= 0"):
        ActionPerturbation(-0.1, 0)
    with pytest.raises(ValueError, match="rate"):
        ActionPerturbation(0.03, 0, rate=1.5)


def test_apply_moves_only_the_tcp_position():
    p = ActionPerturbation(0.05, 3, rate=1.0)
    a = np.array([0.1, 0.2, 0.3, 0.0, 3.1, 0.0, 0.04], np.float32)
    outs = np.stack([p.apply(a) for _ in range(10)])
    assert np.any(outs[:, :2] != a[:2]) and np.all(outs[:, 2:] == a[2:])


def test_disturbed_expert_episode_records_the_experts_targets_and_still_succeeds():
    env = make_env("push_buttons", image_size=32)
    clean = expert_episode(env, make_expert(env, seed=3), 3)
    executed = []
    step = env.step
    env.step = lambda a: executed.append(np.array(a)) or step(a)  # noqa: E731
    shaken = expert_episode(env, make_expert(env, seed=3), 3, perturb=0.03)
    env.step = step
    env.close()
    assert clean["info"]["disturbed_frames"] == 0 and shaken["info"]["disturbed_frames"] > 10
    assert shaken["info"]["success"] and shaken["info"]["perturb"] == 0.03
    # the arm executed the expert's target plus the offset; the dataset holds the expert's target
    diff = np.stack(executed) - shaken["action"]
    moved = np.linalg.norm(diff[:, :3], axis=1)
    assert np.count_nonzero(moved > 1e-6) == shaken["info"]["disturbed_frames"]
    assert moved.max() <= 0.03 + 1e-6 and np.all(diff[:, 2] == 0) and np.all(diff[:, 3:] == 0)
    # and so went off the expert's path: the observed TCP far from the recorded target
    gap = lambda ep: np.linalg.norm(ep["proprio"][:, :2] - ep["action"][:, :2], axis=1)  # noqa: E731
    assert gap(shaken).max() > gap(clean).max() + 0.01
