"""The simulated robot's API: spec, observations, low-level control, stages and failures."""

import numpy as np
import pytest

from sage_jax.sim import list_tasks, make_env, parse_task
from sage_jax.sim import ur5_kinematics as kin
from sage_jax.sim.experts.base import CLOSED, OPEN, R_DOWN

DOWN = kin.canonical_rotvec(R_DOWN)


@pytest.fixture(scope="module")
def push_env():
    env = make_env("push_buttons", seed=0, image_size=64)
    yield env
    env.close()


def test_parse_task_and_unknown_names():
    assert parse_task("push_buttons") == ("push_buttons", None)
    assert parse_task("sort_blocks:endless") == ("sort_blocks", "endless")
    from sage_jax.sim.registry import is_endless
    assert is_endless("sort_blocks", "clutter") and not is_endless("push_buttons", "clutter")  # keyed by task
    assert is_endless("sort_blocks", "clutter_near")
    assert "wipe_dish:distracting" in list_tasks()
    with pytest.raises(ValueError, match="push_buttons:distracting"):
        parse_task("push_button")
    with pytest.raises(ValueError, match="valid variants: distracting"):
        parse_task("wipe_dish:endless")
    with pytest.raises(ValueError, match="sort_blocks:endless"):
        make_env("nope")


def test_spec_and_observation(push_env):
    spec = push_env.spec
    assert (spec.task, spec.fps, spec.proprio_dim, spec.action_dim) == ("push_buttons", 10.0, 7, 7)
    assert spec.cameras == {"camera0": (64, 64, 3)}
    assert spec.stage_names == ("press_yellow", "press_pink", "press_blue")
    obs = push_env.reset(seed=3)
    assert obs["rgb"]["camera0"].shape == (64, 64, 3) and obs["rgb"]["camera0"].dtype == np.uint8
    assert obs["proprio"].shape == (7,) and obs["proprio"].dtype == np.float32
    res = push_env.step(np.r_[push_env.tcp_pose(), 0.0].astype(np.float32))
    assert (res.stage, res.stages_completed, res.failed, res.done) == (0, 0, False, False)
    assert res.info["step"] == 1


def test_reset_is_deterministic_and_seeds_differ(push_env):
    a = push_env.reset(seed=5)["rgb"]["camera0"]
    b = push_env.reset(seed=5)["rgb"]["camera0"]
    c = push_env.reset(seed=6)["rgb"]["camera0"]
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_low_level_control_tracks_target_at_500hz(push_env):
    push_env.reset(seed=0)
    target = push_env.tcp_pose() + np.array([0.05, -0.03, -0.04, 0, 0, 0])
    push_env.set_target(target, 0.02)
    for _ in range(250):  # 0.5 s at 500 Hz
        push_env.advance(0.002)
    np.testing.assert_allclose(push_env.tcp_pose()[:3], target[:3], atol=1e-4)
    assert abs(push_env.gripper_width() - 0.02) < 1e-6
    assert push_env.joint_positions().shape == (6,) and push_env.joint_velocities().shape == (6,)
    np.testing.assert_allclose(kin.forward_pose(push_env.joint_positions())[:3], push_env.tcp_pose()[:3], atol=1e-9)
    assert push_env.observe()["rgb"]["camera0"].shape == (64, 64, 3)


def _press(env, xy):
    from sage_jax.sim.tasks import push_buttons as pb
    res = None
    for z, n in ((0.1, 25), (pb.PRESS_TARGET, 15), (0.1, 15)):
        for _ in range(n):
            res = env.step(np.r_[xy, z, DOWN, CLOSED])
    return res


def test_push_buttons_order_and_wrong_order_failure(push_env):
    push_env.reset(seed=1)
    res = _press(push_env, push_env.task.positions["yellow"][:2])
    assert (res.stages_completed, res.stage, res.failed) == (1, 1, False)
    res = _press(push_env, push_env.task.positions["yellow"][:2])  # the same button again: wrong order
    assert res.failed and res.done and "yellow" in res.info["failure_reason"]


def test_press_registers_at_press_depth_not_on_a_touch(push_env):
    """The expert aims 2 mm past the cap's stop; a press 4 mm shallower still counts, a touch does not."""
    from sage_jax.sim.tasks import push_buttons as pb
    assert pb.CAP_TOP - pb.PRESS_TARGET > pb.PRESS_DEPTH + 0.004
    xy = None

    def hold(z, n=12):
        res = None
        for _ in range(n):
            res = push_env.step(np.r_[xy, z, DOWN, CLOSED])
        return res

    push_env.reset(seed=4)
    xy = push_env.task.positions["yellow"][:2]
    hold(0.1, 25)
    assert hold(pb.CAP_TOP - 0.001).stages_completed == 0  # resting the finger on the cap
    hold(0.1)
    assert hold(pb.PRESS_TARGET + 0.004).stages_completed == 1


def test_sort_blocks_wrong_colour_grasp_fails():
    from sage_jax.sim.tasks import sort_blocks as sb
    env = make_env("sort_blocks", image_size=48)
    env.reset(seed=2)
    p = env.body_pos(env.task.table_blocks("blue")[0])
    for z, w, n in ((0.12, OPEN, 25), (sb.HALF, OPEN, 15), (sb.HALF, CLOSED, 5)):
        for _ in range(n):
            res = env.step(np.r_[p[:2], z, DOWN, w])
    assert res.info["attached"] is not None and res.failed and res.done
    env.close()


def test_grasp_decisions_are_logged_where_they_are_decided():
    """env.grasp_checks: one entry per close that reached a block's width, with the nearest block's centre
    in the TCP frame at that moment and what was held; a close 30 mm beside a block misses and says so."""
    from sage_jax.sim.env import GRASP_TOLERANCE_XY
    from sage_jax.sim.tasks import sort_blocks as sb
    env = make_env("sort_blocks", image_size=32)
    try:
        env.reset(seed=2)
        red = env.task.table_blocks("red")[0]
        p = env.body_pos(red)

        def close_at(xy):
            for z, w, n in ((0.12, OPEN, 25), (sb.HALF, OPEN, 15), (sb.HALF, CLOSED, 5), (0.12, CLOSED, 10)):
                for _ in range(n):
                    env.step(np.r_[xy, z, DOWN, w])

        close_at(p[:2] + [0.030, 0.0])
        assert env.attached is None and len(env.grasp_checks) == 1
        miss = env.grasp_checks[0]
        assert miss["object"] == red and miss["held"] is None
        assert 26 < np.hypot(*miss["offset_mm"][:2]) < 34 and 1000 * GRASP_TOLERANCE_XY < 26
        close_at(p[:2])
        hit = env.grasp_checks[1]
        assert env.attached == red and hit["held"] == red and hit["step"] > miss["step"]
        assert np.hypot(*hit["offset_mm"][:2]) < 6
        env.reset(seed=2)
        assert env.grasp_checks == []
    finally:
        env.close()


def test_distracting_variants_add_unseen_colours():
    env = make_env("push_buttons:distracting", image_size=48)
    assert env.has_body("cap_grey")
    env = make_env("sort_blocks", variant="distracting", image_size=48)
    assert env.has_body("yellow_0") and env.has_body("green_0")
    env = make_env("wipe_dish:distracting", image_size=48)
    assert env.has_body("distractor_green")


def test_push_buttons_clutter_variant():
    # :clutter (a variant to train on): the default variant's panel for the same seed, plus 0-2 extra
    # buttons per scene, in view, clear of the panel and of each other, in saturated colours at least 25°
    # of hue from the task's three and never grey; a press on one is a wrong-order failure.
    import colorsys
    from sage_jax.sim.tasks import push_buttons as pb
    assert "push_buttons:clutter" in list_tasks()
    plain, env = make_env("push_buttons", image_size=32), make_env("push_buttons:clutter", image_size=32)
    task_hues = [colorsys.rgb_to_hsv(*map(float, pb.COLOURS[c].split()[:3]))[0] * 360 for c in pb.ORDER]
    counts, clutter_seed = set(), None
    try:
        for seed in range(40):
            plain.reset(seed=seed)
            env.reset(seed=seed)
            for b in pb.ORDER:
                np.testing.assert_array_equal(env.task.positions[b], plain.task.positions[b])
            extra = [b for b in env.task.positions if b.startswith("clutter_")]
            counts.add(len(extra))
            for b in extra:
                p = env.task.positions[b][:2]
                others = [q[:2] for c, q in env.task.positions.items() if c != b]
                assert min(np.linalg.norm(p - q) for q in others) >= 0.11 - 1e-9, (seed, b)
                assert np.all(np.abs(env.camera_uv(env.task.positions[b] + [0, 0, 0.04])) < 0.9), (seed, b)
                rgba = env.model.geom_rgba[env.model.geom(f"cap_{b}").id]
                h, s, v = colorsys.rgb_to_hsv(*map(float, rgba[:3]))
                assert s >= pb.CLUTTER_SATURATION[0] - 1e-6 and v >= pb.CLUTTER_VALUE[0] - 1e-6, (seed, b, rgba)
                assert min(abs((h * 360 - t + 180) % 360 - 180) for t in task_hues) >= 25 - 1e-6, (seed, b, h)
            for b in set(env.task.buttons) - set(env.task.positions):  # left out: under the table
                assert env.body_pos(f"cap_{b}")[2] < -0.5
            if extra and clutter_seed is None:
                clutter_seed = seed
        assert counts == {0, 1, 2}
        env.reset(seed=clutter_seed)
        res = _press(env, env.task.positions["clutter_0"][:2])
        assert res.failed and res.done and "clutter_0" in res.info["failure_reason"]
    finally:
        plain.close()
        env.close()


@pytest.mark.parametrize("variant, red_gap, blue_gap, any_gap, orange",
                         [("clutter", 40, 40, 25, 0.0), ("clutter_near", 20, 20, 20, 0.4),
                          ("clutter_orange", 20, 40, 20, 1 / 3)])
def test_sort_blocks_clutter_variant(variant, red_gap, blue_gap, any_gap, orange):
    # :clutter (a variant to train on): the endless variant's scene for the same seed, plus 0-2 blocks in the
    # rack's free slots, in saturated colours at least 40° of hue from red and blue and 25° from the
    # distracting yellow and green; it restocks and counts like :endless, and grasping one is a failure.
    # :clutter_near is the same with hues down to 20° from all four, the orange between red and yellow too;
    # :clutter_orange is :clutter plus that orange gap alone (one block in three), still 40° from blue.
    import colorsys
    from sage_jax.sim.tasks import sort_blocks as sb
    assert f"sort_blocks:{variant}" in list_tasks()
    hue = {c: colorsys.rgb_to_hsv(*map(float, sb.COLOURS[c].split()[:3]))[0] * 360
           for c in ("red", "blue", "yellow", "green")}
    plain, env = make_env("sort_blocks:endless", image_size=32), make_env(f"sort_blocks:{variant}", image_size=32)
    counts, clutter_seed, hues = set(), None, []
    try:
        assert env.task.endless and env.task.goal == 50 and env.task.max_steps == plain.task.max_steps
        for seed in range(30):
            plain.reset(seed=seed)
            env.reset(seed=seed)
            assert env.task.table_blocks("red") == plain.task.table_blocks("red")
            assert env.task.table_blocks("blue") == plain.task.table_blocks("blue")
            for b in plain.task.blocks:
                np.testing.assert_array_equal(env.body_pos(b), plain.body_pos(b))
            extra = [b for b in env.task.table_blocks() if b.startswith("clutter_")]
            counts.add(len(extra))
            centres = {b: env.body_pos(b)[:2] for b in env.task.table_blocks()}
            for b in extra:
                p = centres[b]
                assert np.abs(env.task.slots - p).max(axis=1).min() <= sb.SLOT_JITTER + 1e-9, (seed, b)
                assert min(np.linalg.norm(p - q) for o, q in centres.items() if o != b) >= 0.07, (seed, b)
                rgba = env.model.geom_rgba[env.model.geom(f"{b}_box").id]
                h, sat, v = colorsys.rgb_to_hsv(*map(float, rgba[:3]))
                assert sat >= 0.6 - 1e-6 and v >= 0.6 - 1e-6, (seed, b, rgba)
                gap = {c: abs((h * 360 - t + 180) % 360 - 180) for c, t in hue.items()}
                assert gap["red"] >= red_gap - 1e-6 and gap["blue"] >= blue_gap - 1e-6, (seed, b, gap)
                assert min(gap.values()) >= any_gap - 1e-6, (seed, b, gap)
                hues.append(h * 360)
            for b in set(env.task.blocks) - set(env.task.on_table):  # left out or spare: under the table
                assert env.body_pos(b)[2] < -0.4, (seed, b)
            if extra and clutter_seed is None:
                clutter_seed = seed
        assert counts == {0, 1, 2}
        # between red and yellow (orange): only :clutter_near and :clutter_orange have hard negatives there
        assert any(hue["red"] < h < hue["yellow"] for h in hues) == (orange > 0), sorted(hues)
        # ... and how often: the share of the variant's clutter colours that fall there
        ranges, weights = sb.CLUTTER_COLOURS[variant]
        rng = np.random.default_rng(0)
        drawn = [colorsys.rgb_to_hsv(*sb.hue_colour(rng, ranges, weights=weights)[:3])[0] * 360 for _ in range(3000)]
        share = np.mean([hue["red"] < h < hue["yellow"] for h in drawn])
        assert abs(share - orange) < 0.03, (variant, share)
        env.reset(seed=clutter_seed)
        p = env.body_pos("clutter_0")
        for z, w, n in ((0.12, OPEN, 25), (0.02, OPEN, 15), (0.02, CLOSED, 5)):
            for _ in range(n):
                res = env.step(np.r_[p[:2], z, DOWN, w])
        assert res.info["attached"] == "clutter_0" and res.failed and res.done
        assert "clutter_0" in res.info["failure_reason"]
    finally:
        plain.close()
        env.close()


def test_every_button_is_in_the_wrist_view_at_the_home_pose():
    # A policy sees only its last frames, so it can find the next button only if it is in view from the
    # pose the expert returns to between presses (the home pose).
    for name in ("push_buttons:distracting", "push_buttons:scattered", "push_buttons:clutter"):
        env = make_env(name, image_size=32)
        try:
            for seed in range(30):
                env.reset(seed=seed)
                for b, p in env.task.positions.items():
                    uv = env.camera_uv(p + [0, 0, 0.04])
                    assert np.all(np.abs(uv) < 0.9), (name, seed, b, uv)
            env.reset(seed=0)
            assert np.isnan(env.camera_uv(env.tcp_matrix()[:3, 3] + [0, 0, 0.5])).all()  # above the camera
        finally:
            env.close()


def test_push_buttons_panel_layout():
    # Default layout: yellow, pink, blue in a row on a panel whose pose and spacing vary per scene; the
    # distracting grey button is elsewhere; :scattered keeps the free placement (seed 0 = the fixture's scene).
    from sage_jax.sim.tasks import push_buttons as pb
    env = make_env("push_buttons:distracting", image_size=32)
    centres, yaws = [], []
    try:
        for seed in range(40):
            env.reset(seed=seed)
            y, k, b, g = (env.task.positions[c][:2] for c in ("yellow", "pink", "blue", "grey"))
            np.testing.assert_allclose(k, (y + b) / 2, atol=1e-9)  # pink in the middle of the row
            spacing = np.linalg.norm(b - k)
            assert pb.PANEL_SPACING[0] - 1e-9 <= spacing <= pb.PANEL_SPACING[1] + 1e-9
            assert min(np.linalg.norm(g - q) for q in (y, k, b)) >= 0.11
            d = (b - y) / np.linalg.norm(b - y)
            yaws.append(np.arctan2(-d[0], d[1]))
            centres.append(k)
        centres, yaws = np.array(centres), np.array(yaws)
        assert np.all(np.abs(centres - pb.PANEL_CENTRE) <= pb.PANEL_JITTER + 1e-9)
        assert np.all(np.abs(yaws) <= pb.PANEL_YAW + 1e-9)
        assert centres.std(0).min() > 0.01 and yaws.std() > 0.05  # the panel does move
    finally:
        env.close()
    env = make_env("push_buttons:scattered", image_size=32)
    try:
        env.reset(seed=0)
        y, k, b = (env.task.positions[c][:2] for c in pb.ORDER)
        assert "grey" not in env.task.positions
        assert np.linalg.norm(k - (y + b) / 2) > 0.02  # not a row
    finally:
        env.close()


def test_wipe_dish_arrangement():
    # Default layout: cloth, basin and dish in one arrangement that moves and turns per scene, all in view
    # from the home pose and well apart; :scattered keeps the free placement.
    from sage_jax.sim.tasks import wipe_dish as wd
    env = make_env("wipe_dish:distracting", image_size=32)
    basins = []
    try:
        for seed in range(30):
            env.reset(seed=seed)
            xy = env.task.xy
            ps = [xy[n] for n in ("cloth", "basin", "dish")]
            assert min(np.linalg.norm(ps[i] - ps[j]) for i in range(3) for j in range(i + 1, 3)) >= 0.21
            for n in ("cloth", "basin", "dish"):
                assert np.linalg.norm(xy[n] - wd.ARRANGEMENT[n]) < 0.07, (seed, n, xy[n])
                assert np.all(np.abs(env.camera_uv(np.r_[xy[n], 0.02])) < 0.9), (seed, n)
            basins.append(xy["basin"])
        assert np.std(basins, axis=0).min() > 0.01
    finally:
        env.close()
    env = make_env("wipe_dish:scattered", image_size=32)
    try:
        far = 0
        for seed in range(10):
            env.reset(seed=seed)
            far += any(np.linalg.norm(env.task.xy[n] - wd.ARRANGEMENT[n]) > 0.07 for n in ("cloth", "basin", "dish"))
        assert far >= 8
    finally:
        env.close()


def test_sort_blocks_layout():
    # Default layout: the rack's 8 slots, each block within SLOT_JITTER of one, 6 of the 8 taken (all 8 with the
    # distracting colours), the colours shuffled over the slots, all in view from the home pose. :patch keeps
    # version 3's patch, and :scattered the wider patch and ±45° yaw of the first landings.
    from sage_jax.sim.tasks import sort_blocks as sb

    def block_poses(env):
        out = []
        for b in sorted(env.task.on_table):
            q = env.body_quat(b)
            out.append((b, env.body_pos(b)[:2], 2.0 * np.arctan2(q[3], q[0])))
        return out

    for name, n in (("sort_blocks", 6), ("sort_blocks:distracting", 8)):
        env = make_env(name, image_size=32)
        red_slots = set()
        try:
            for seed in range(20):
                env.reset(seed=seed)
                poses = block_poses(env)
                slots = env.task.slots
                assert len(poses) == n and slots.shape == (8, 2)
                assert np.all(np.abs(slots - np.asarray(sb.RACK_CENTRE)) < 0.19)
                taken = []
                for b, xy, yaw in poses:
                    d = np.abs(slots - xy).max(axis=1)
                    assert d.min() <= sb.SLOT_JITTER + 1e-9, (seed, b, xy)
                    taken.append(int(d.argmin()))
                    if b.startswith("red"):
                        red_slots.add(int(d.argmin()))
                    assert abs(yaw) <= sb.SLOT_YAW + 1e-6
                    assert np.all(np.abs(env.camera_uv(np.r_[xy, sb.HALF])) < 0.9), (seed, xy)
                assert len(set(taken)) == n  # one block per slot
        finally:
            env.close()
        assert len(red_slots) == 8  # every slot holds a red block in some scene
    env = make_env("sort_blocks:patch", image_size=32)
    yaws = []
    try:
        for seed in range(20):
            env.reset(seed=seed)
            poses = block_poses(env)
            assert len(poses) == 6
            for _, xy, yaw in poses:
                assert sb.BLOCK_X[0] <= xy[0] <= sb.BLOCK_X[1] and sb.BLOCK_Y[0] <= xy[1] <= sb.BLOCK_Y[1]
                assert abs(yaw) <= sb.BLOCK_YAW + 1e-6
                assert np.all(np.abs(env.camera_uv(np.r_[xy, sb.HALF])) < 0.9), (seed, xy)
                yaws.append(yaw)
        assert np.std(yaws) > 0.1  # the blocks do turn
    finally:
        env.close()
    env = make_env("sort_blocks:scattered", image_size=32)
    try:
        yaws = [yaw for seed in range(10) for _, _, yaw in (env.reset(seed=seed), block_poses(env))[1]]
        assert max(abs(y) for y in yaws) > sb.BLOCK_YAW + 0.1
    finally:
        env.close()


def test_hue_colour_draws_its_ranges_by_width_or_by_weights():
    import colorsys
    from sage_jax.sim.tasks.base import hue_colour
    hues = ((10.0, 20.0), (100.0, 190.0))

    def share_of_first(weights, n=2000):
        rng = np.random.default_rng(0)
        h = [colorsys.rgb_to_hsv(*hue_colour(rng, hues, weights=weights)[:3])[0] * 360 for _ in range(n)]
        assert all(10 - 1e-6 <= x <= 20 + 1e-6 or 100 - 1e-6 <= x <= 190 + 1e-6 for x in h)
        return np.mean([x < 50 for x in h])

    assert abs(share_of_first(None) - 0.1) < 0.03  # by width: 10 of 100 degrees
    assert abs(share_of_first((1.0, 1.0)) - 0.5) < 0.04
    assert share_of_first((1.0, 0.0)) == 1.0
    for bad in ((1.0,), (1.0, -1.0), (0.0, 0.0)):
        with pytest.raises(ValueError, match="expected 2 non-negative weights, one per hue range"):
            hue_colour(np.random.default_rng(0), hues, weights=bad)
