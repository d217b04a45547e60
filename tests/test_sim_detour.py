"""Wrong-colour detours in the sort_blocks demonstrations (collect --detour): the arm hovers over a block of
the other colour before it comes to the right one, while the recorded actions go straight to the right one;
empty-slot detours (collect --empty_detour) stop over a rack slot without a block the same way; aim detours
(collect --aim_detour) stop beside the block being grasped, then over it, while the recorded descent goes straight
down."""

import numpy as np
import pytest

from sage_jax.sim import make_env, make_expert
from sage_jax.sim.collect_lib import collect
from sage_jax.sim.rollout import expert_episode


def _detour_rows(env, seed, rate, steps=700, empty=0.0):
    """Per step: recorded action, executed action, the expert's detour target (or None), the xy of the
    blocks on the table whose colour is not the next one, and the xy of all the blocks on the table."""
    env.reset(seed=seed)
    expert = make_expert(env, seed=seed)
    expert.detour = rate
    expert.empty_detour = empty
    rows = []
    for _ in range(steps):
        a = expert.act()
        detour = None if expert._detour is None else np.array(expert._detour["to"])
        executed = a.copy()
        executed[:3] += expert.executed_offset
        task = env.task
        wrong = [env.body_pos(b)[:2] for b in task.table_blocks() if task.colour(b) != task.expected_colour]
        table = [env.body_pos(b)[:2] for b in task.table_blocks()]
        rows.append((a, executed, detour, np.array(wrong), np.array(table)))
        if env.step(executed).done:
            break
    return expert, rows


def test_detours_hover_over_a_wrong_block_while_the_recorded_actions_go_to_the_right_one():
    env = make_env("sort_blocks", image_size=32)
    try:
        expert, rows = _detour_rows(env, 3, 1.0)
        assert env.task.completed == 4 and not env.task.failed  # every approach detoured, and still sorted
        starts = [s for tag, s in expert.events if tag == "detour"]
        assert len(starts) == 4
        for s in starts:
            target = rows[s][2]
            seg = [r for r in rows[s:] if r[2] is not None and np.array_equal(r[2], target)]
            executed = np.stack([r[1][:2] for r in seg])
            recorded = np.stack([r[0][:2] for r in seg])
            # the executed target reaches the detour's hover point; the recorded ones stay ≥ 3 cm away from it
            assert np.linalg.norm(executed - target[:2], axis=1).min() < 0.005
            assert np.linalg.norm(recorded - target[:2], axis=1).min() > 0.03
            # the detour's hover point is over a block of the other colour (within the 1 cm aim jitter)
            assert np.abs(rows[s][3] - target[:2]).max(axis=1).min() < 0.011
        # outside the detours the executed actions are the recorded ones
        plain = [r for r in rows if r[2] is None]
        assert plain and all(np.array_equal(r[0], r[1]) for r in plain)
    finally:
        env.close()


def test_empty_slot_detours_stop_over_a_slot_without_a_block_and_keep_the_recorded_actions_on_the_plan():
    env = make_env("sort_blocks", image_size=32)
    try:
        for rate, stops in ((0.0, 1), (1.0, 2)):
            expert, rows = _detour_rows(env, 3, rate, steps=900, empty=1.0)
            assert env.task.completed == 4 and not env.task.failed
            starts = [s for tag, s in expert.events if tag == "detour"]
            assert len(starts) == 4
            slots = env.task.slots
            for s in starts:
                seen = []  # the detour's stops in the order the executed target goes to them
                for r in rows[s:]:
                    if r[2] is None:
                        break
                    if not seen or not np.array_equal(seen[-1][0], r[2]):
                        seen.append((r[2], r[3]))
                assert len(seen) == stops
                over_empty = 0
                for target, _ in seen:
                    seg = [r for r in rows[s:] if r[2] is not None and np.array_equal(r[2], target)]
                    executed = np.stack([r[1][:2] for r in seg])
                    recorded = np.stack([r[0][:2] for r in seg])
                    at_stop = np.linalg.norm(executed - target[:2], axis=1) < 0.005
                    # the executed target holds at the stop while the recorded one moves on along the plan (which
                    # may pass near an empty slot on its way to the right block) and ends ≥ 3 cm away
                    off = np.linalg.norm(recorded - target[:2], axis=1)[at_stop]
                    assert at_stop.sum() >= 2 and off[-1] > 0.03
                    wrong, table = seg[0][3], seg[0][4]
                    over_wrong = len(wrong) and np.abs(wrong - target[:2]).max(axis=1).min() < 0.011
                    # over a slot (within the 1 cm aim jitter) that no block on the table is within 2 cm of
                    empty = (np.abs(slots - target[:2]).max(axis=1).min() < 0.011
                             and np.linalg.norm(table - target[:2], axis=1).min() > 0.02)
                    assert over_wrong or empty
                    over_empty += bool(empty)
                assert over_empty == 1  # one stop per detour over an empty slot, the other (if any) over a wrong block
    finally:
        env.close()


def test_aim_detours_stop_beside_the_block_then_over_it_while_the_recorded_descent_goes_straight_down(
        sort_blocks_scene):
    from sage_jax.sim.experts.sort_blocks import AIM_DETOUR_HEIGHT, AIM_DETOUR_MM

    env, expert = sort_blocks_scene.env, sort_blocks_scene.expert(3, aim_detour=1.0)

    def record(a, executed):  # recorded action, executed action, detour stop (or None), planned target, TCP
        stop = None if expert._detour is None else np.array(expert._detour["to"])
        return (a, executed, stop, expert.queue[0].pos.copy() if expert.queue else None,
                env.tcp_matrix()[:3, 3].copy())

    # every grasp detoured, one detour before each close, and still sorted
    rows, starts, closes = sort_blocks_scene.run(expert, record, "aim_detour", steps=700)
    for s, close in zip(starts, closes):
        plan = rows[s][3]  # the descent's target: the block (within its aim jitter), at grasp height
        seg = rows[s:close]
        stops = []
        for r in seg:
            if r[2] is not None and (not stops or not np.array_equal(stops[-1], r[2])):
                stops.append(r[2])
        assert len(stops) == 2
        beside, over = stops
        assert AIM_DETOUR_MM[0] - 0.1 <= 1000 * np.linalg.norm(beside[:2] - plan[:2]) <= AIM_DETOUR_MM[1] + 0.1
        assert np.allclose(over[:2], plan[:2]) and over[2] == beside[2]
        assert AIM_DETOUR_HEIGHT[0] <= beside[2] <= AIM_DETOUR_HEIGHT[1]
        executed = np.stack([r[1][:3] for r in seg])
        # the executed target reaches the stop beside the block, and the arm's TCP stays above the block's
        # top (0.04 m) until it is over it again
        at_beside = np.linalg.norm(executed - beside, axis=1) < 0.005
        assert at_beside.sum() >= 2
        first_over = int(np.argmax(np.linalg.norm(executed - over, axis=1) < 0.005))
        assert first_over > np.flatnonzero(at_beside)[-1]
        tcp = np.stack([r[4] for r in seg])
        off = np.linalg.norm(tcp[:, :2] - plan[:2], axis=1)
        assert tcp[(off > 0.022) & (np.arange(len(seg)) > 0), 2].min() > 0.045
        # the recorded actions go straight down to the block, gripper open, and never to the stop beside it
        recorded = np.stack([r[0] for r in seg])
        assert np.linalg.norm(recorded[:, :2] - plan[:2], axis=1).max() < 0.008
        assert np.all(recorded[:, 6] > 0.08)
        assert np.linalg.norm(recorded[:, :2] - beside[:2], axis=1).min() > 0.02


def test_low_aim_detours_come_down_beside_the_block_between_the_jaws_line_and_slide_over_it_undisturbed(
        sort_blocks_scene):
    from sage_jax.sim.experts.sort_blocks import LOW_AIM_DETOUR_ACROSS_MM, LOW_AIM_DETOUR_MM

    env, expert = sort_blocks_scene.env, sort_blocks_scene.expert(4, low_aim_detour=1.0)
    blocks = list(env.task.table_blocks())

    def record(a, executed):  # recorded action, executed action, planned target, TCP, fingertip xy, blocks' xy
        fingers = [env.data.body(f"{n}_body").xpos[:2].copy() for n in ("finger_left", "finger_right")]
        return (a, executed, expert.queue[0].pos.copy() if expert.queue else None,
                env.tcp_matrix()[:3, 3].copy(), fingers, {b: env.body_pos(b)[:2] for b in blocks})

    rows, starts, closes = sort_blocks_scene.run(expert, record, "low_aim_detour", steps=700)
    assert not [s for tag, s in expert.events if tag == "aim_detour"]
    for s, close in zip(starts, closes):
        plan = rows[s][2]  # the descent's target: the block (within its aim jitter), at grasp height
        seg = rows[s:close]
        executed = np.stack([r[1][:3] for r in seg])
        # the executed target's farthest point off the block: at grasp height, 25-40 mm off along the
        # fingers' faces and at most 12 mm along the jaws' line (the line between the two fingers)
        far = executed[int(np.argmax(np.linalg.norm(executed[:, :2] - plan[:2], axis=1)))]
        assert abs(far[2] - plan[2]) < 0.002  # (the executed target carries the action noise)
        left, right = seg[0][4]
        jaws = (left - right) / np.linalg.norm(left - right)
        d = far[:2] - plan[:2]
        across = 1000 * abs(d @ jaws)
        along = 1000 * np.sqrt(max(d @ d - (d @ jaws) ** 2, 0.0))
        assert across <= LOW_AIM_DETOUR_ACROSS_MM + 3 and LOW_AIM_DETOUR_MM[0] - 3 <= along <= LOW_AIM_DETOUR_MM[1] + 3
        # the arm really got there at grasp height (within 8 mm), and the block did not move meanwhile
        tcp = np.stack([r[3] for r in seg])
        near_far = np.linalg.norm(tcp - far, axis=1)
        assert near_far.min() < 0.008 and tcp[int(np.argmin(near_far)), 2] < 0.03
        block = min(blocks, key=lambda b: np.linalg.norm(seg[0][5][b] - plan[:2]))
        moved = max(np.linalg.norm(r[5][block] - seg[0][5][block]) for r in seg)
        assert moved < 0.002
        # the recorded actions go straight down to the block, gripper open, never to the stop beside it
        recorded = np.stack([r[0] for r in seg])
        assert np.linalg.norm(recorded[:, :2] - plan[:2], axis=1).max() < 0.008
        assert np.all(recorded[:, 6] > 0.08)


def test_rate_zero_changes_nothing_and_other_experts_refuse_detours():
    env = make_env("sort_blocks", image_size=32)
    try:
        plain = expert_episode(env, make_expert(env, seed=5), 5)
        zero = expert_episode(env, make_expert(env, seed=5), 5, detour=0.0, empty_detour=0.0, aim_detour=0.0)
        assert np.array_equal(plain["action"], zero["action"]) and zero["info"]["detours"] == 0
        assert zero["info"]["aim_detours"] == 0
        assert zero["info"]["disturbed_frames"] == 0
        some = expert_episode(env, make_expert(env, seed=5), 5, detour=0.5)
        assert some["info"]["success"] and some["info"]["detours"] >= 1 and some["info"]["disturbed_frames"] > 0
        aimed = expert_episode(env, make_expert(env, seed=5), 5, aim_detour=0.5)
        assert aimed["info"]["success"] and aimed["info"]["aim_detours"] >= 1 and aimed["info"]["detours"] == 0
        low = expert_episode(env, make_expert(env, seed=5), 5, low_aim_detour=0.5)
        assert low["info"]["success"] and low["info"]["low_aim_detours"] >= 1 and low["info"]["aim_detours"] == 0
        assert zero["info"]["low_aim_detours"] == 0
        with pytest.raises(ValueError, match="aim_detour=2.0: expected a probability"):
            expert_episode(env, make_expert(env, seed=5), 5, aim_detour=2.0)
        with pytest.raises(ValueError, match="probability per approach"):
            expert_episode(env, make_expert(env, seed=5), 5, detour=1.5)
        with pytest.raises(ValueError, match="empty_detour=-0.1: expected a probability"):
            expert_episode(env, make_expert(env, seed=5), 5, empty_detour=-0.1)
    finally:
        env.close()
    env = make_env("push_buttons", image_size=32)
    try:
        with pytest.raises(ValueError, match="only sort_blocks"):
            expert_episode(env, make_expert(env, seed=0), 0, detour=0.2)
        with pytest.raises(ValueError, match="flag --empty_detour is for sort_blocks"):
            expert_episode(env, make_expert(env, seed=0), 0, empty_detour=0.2)
        with pytest.raises(ValueError, match="flag --aim_detour is for sort_blocks"):
            expert_episode(env, make_expert(env, seed=0), 0, aim_detour=0.2)
        with pytest.raises(ValueError, match="flag --low_aim_detour is for sort_blocks"):
            expert_episode(env, make_expert(env, seed=0), 0, low_aim_detour=0.2)
        with pytest.raises(ValueError, match="flag --pregrasp_pause is for sort_blocks"):  # not a detour, as strict
            expert_episode(env, make_expert(env, seed=0), 0, pregrasp_pause=0.2)
    finally:
        env.close()


def test_collect_records_the_detour_rate_and_keeps_it(tmp_path):
    out = tmp_path / "ds"
    with pytest.raises(ValueError, match="--detour is for sort_blocks"):
        collect("push_buttons", 1, tmp_path / "pb", workers=1, image_size=32, detour=0.3, log=lambda m: None)
    collect("sort_blocks", 1, out, workers=1, image_size=32, detour=0.5, log=lambda m: None)
    from sage_jax.data.dataset import Dataset
    ds = Dataset.open(out)
    assert ds.manifest["metadata"]["detour"] == 0.5 and ds.load_episode(0).info["detours"] >= 1
    assert ds.manifest["metadata"]["empty_detour"] == 0.0 and ds.manifest["metadata"]["aim_detour"] == 0.0
    with pytest.raises(ValueError, match="detour=0.5, not 0.0.*--detour"):
        collect("sort_blocks", 2, out, workers=1, image_size=32, log=lambda m: None)
    with pytest.raises(ValueError, match="empty_detour=0.0, not 0.3.*--empty_detour"):
        collect("sort_blocks", 2, out, workers=1, image_size=32, detour=0.5, empty_detour=0.3, log=lambda m: None)
    with pytest.raises(ValueError, match="aim_detour=0.0, not 0.4.*--aim_detour"):
        collect("sort_blocks", 2, out, workers=1, image_size=32, detour=0.5, aim_detour=0.4, log=lambda m: None)
    with pytest.raises(ValueError, match="--aim_detour is for sort_blocks"):
        collect("push_buttons", 1, tmp_path / "pb", workers=1, image_size=32, aim_detour=0.3, log=lambda m: None)
    with pytest.raises(ValueError, match="low_aim_detour=0.0, not 0.4.*--low_aim_detour"):
        collect("sort_blocks", 2, out, workers=1, image_size=32, detour=0.5, low_aim_detour=0.4, log=lambda m: None)
    assert len(Dataset.open(out)) == 1
