"""Pre-grasp pauses in the sort_blocks demonstrations (collect --pregrasp_pause): the descent stops over the block
at a pre-grasp height and waits there, executed and recorded alike."""

import numpy as np
import pytest

from sage_jax.sim import make_env, make_expert
from sage_jax.sim.collect_lib import collect
from sage_jax.sim.rollout import expert_episode


def test_pregrasp_pauses_wait_over_the_block_before_the_last_descent_as_recorded(sort_blocks_scene):
    from sage_jax.sim.experts.sort_blocks import PREGRASP_HEIGHT, PREGRASP_HOLD

    env, expert = sort_blocks_scene.env, sort_blocks_scene.expert(4, pregrasp_pause=1.0)
    blocks = list(env.task.table_blocks())

    def record(a, executed):  # recorded action, the expert's executed offset, TCP position, the blocks' xy
        return (a, expert.executed_offset.copy(), env.tcp_matrix()[:3, 3].copy(),
                {b: env.body_pos(b)[:2] for b in blocks})

    rows, starts, closes = sort_blocks_scene.run(expert, record, "pregrasp_pause")
    assert all(np.array_equal(off, np.zeros(3)) for _, off, _, _ in rows)  # nothing executed differently
    for s, close in zip(starts, closes):
        tcp = np.stack([r[2] for r in rows[s:close]])
        # the arm comes to rest at the pre-grasp height: the steps at that height (+-3 mm) within the range
        low, high = PREGRASP_HEIGHT
        at = np.flatnonzero((tcp[:, 2] > low - 0.003) & (tcp[:, 2] < high + 0.003))
        still = at[1:][np.linalg.norm(np.diff(tcp[at], axis=0), axis=1) < 0.002]
        assert len(still) >= PREGRASP_HOLD[0] - 1
        # over the block it then grasps (the block under the close), within the aim jitter
        held = next(c for c in env.grasp_checks if c["step"] >= close and c["held"])["held"]
        xy = rows[s][3][held]
        assert np.linalg.norm(tcp[still, :2] - xy, axis=1).max() < 0.012
        # and the recorded actions say the same: the wait is in them, gripper open
        recorded = np.stack([r[0] for r in rows[s:close]])
        assert np.any(np.abs(recorded[:, 2] - tcp[still[0], 2]) < 0.004) and np.all(recorded[:, 6] > 0.08)


def test_pregrasp_pause_rate_zero_changes_nothing_and_is_recorded_by_collect(tmp_path):
    env = make_env("sort_blocks", image_size=32)
    try:
        plain = expert_episode(env, make_expert(env, seed=5), 5)
        zero = expert_episode(env, make_expert(env, seed=5), 5, pregrasp_pause=0.0)
        assert np.array_equal(plain["action"], zero["action"]) and zero["info"]["pregrasp_pauses"] == 0
        some = [expert_episode(env, make_expert(env, seed=s), s, pregrasp_pause=0.5)["info"] for s in (5, 6, 7, 8)]
        assert all(i["success"] and i["disturbed_frames"] == 0 for i in some)  # a waypoint, not a detour
        assert 4 <= sum(i["pregrasp_pauses"] for i in some) <= 12  # about half of the 16 grasps
        with pytest.raises(ValueError, match="pregrasp_pause=1.5: expected a probability"):
            expert_episode(env, make_expert(env, seed=5), 5, pregrasp_pause=1.5)
    finally:
        env.close()
    out = tmp_path / "ds"
    collect("sort_blocks", 1, out, workers=1, image_size=32, pregrasp_pause=0.5, log=lambda m: None)
    from sage_jax.data.dataset import Dataset
    ds = Dataset.open(out)
    assert ds.manifest["metadata"]["pregrasp_pause"] == 0.5 and "pregrasp_pauses" in ds.load_episode(0).info
    with pytest.raises(ValueError, match="pregrasp_pause=0.5, not 0.0.*--pregrasp_pause"):
        collect("sort_blocks", 2, out, workers=1, image_size=32, log=lambda m: None)
    assert len(Dataset.open(out)) == 1
