"""Rotations, normaliser, window sampler (edge padding, determinism) and soft labels."""

import numpy as np
import pytest

from sage_jax.data import rotation as rot
from sage_jax.data.dataset import Dataset, Labels
from sage_jax.data.normalizer import MinMaxNormalizer
from sage_jax.data.sampler import WindowSampler, WindowSpec
from sage_jax.data.transforms import DataTransform, from_model_space, to_model_space
from sage_jax.labeling.soft_labels import soft_labels


def test_rotation_round_trips_including_near_pi():
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(200, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi - 1e-3, 190), np.full(10, np.pi - 1e-6)])
    v = axes * angles[:, None]
    back = rot.rot6d_to_axis_angle(rot.axis_angle_to_rot6d(v))
    np.testing.assert_allclose(rot.axis_angle_to_matrix(back), rot.axis_angle_to_matrix(v), atol=1e-6)
    np.testing.assert_allclose(back[:190], v[:190], atol=1e-6)
    x = np.concatenate([rng.normal(size=(5, 3)), v[:5], rng.uniform(size=(5, 1))], -1)
    np.testing.assert_allclose(from_model_space(to_model_space(x, "rot6d"), "rot6d"), x, atol=1e-5)


def test_normaliser_range_and_guard():
    data = np.array([[0.0, 5.0, 1.0], [2.0, 5.0, -1.0], [1.0, 5.00001, 0.0]])
    n = MinMaxNormalizer.fit(data, identity=[False, False, True])
    y = n.normalize(data)
    np.testing.assert_allclose(y[:, 0], [-1, 1, 0], atol=1e-6)
    assert np.all(np.abs(y[:, 1]) < 1e-4)  # constant dim is centred, not blown up
    np.testing.assert_allclose(y[:, 2], data[:, 2])  # identity dim untouched
    np.testing.assert_allclose(n.unnormalize(y), data, atol=1e-5)
    np.testing.assert_allclose(MinMaxNormalizer.from_json(n.to_json()).normalize(data), y)


def test_soft_labels_interpolate_boundaries():
    q = soft_labels([0, 0, 0, 0, 1, 1, 1, 1], 2, delta=2)
    np.testing.assert_allclose(q[:, 1], [0, 0, 0, 0.25, 0.5, 0.75, 1, 1])
    np.testing.assert_allclose(q.sum(1), 1)
    np.testing.assert_array_equal(soft_labels([0, 1, 1], 2, 0), np.eye(2)[[0, 1, 1]])


@pytest.fixture
def ramp_dataset(tmp_path):
    ds = Dataset.create(tmp_path / "d", task="t", fps=10, stage_names=["a", "b"], cameras={"camera0": (4, 4)})
    T = 20
    frames = np.repeat(np.arange(T, dtype=np.uint8)[:, None, None, None], 4, 1).repeat(4, 2).repeat(3, 3)
    prop = np.zeros((T, 7), np.float32)
    prop[:, 0] = np.arange(T)
    ds.append_episode(rgb={"camera0": frames}, proprio=prop, action=prop.copy(),
                      labels=Labels.from_stages([0] * 10 + [1] * 10, "sim"))
    return ds


def test_window_sampler_edge_padding(ramp_dataset):
    spec = WindowSpec(window=4, n_obs_steps=2, horizon=16, n_action_steps=8, diffusion_frames=2)
    tr = DataTransform.fit(ramp_dataset, [0], "none")
    s = WindowSampler(ramp_dataset, [0], spec, tr)
    # window ends: t <= T - horizon + n_action_steps + n_obs_steps - 2 = 20 - 16 + 8 + 2 - 2 = 12
    assert s.index[:, 1].tolist() == list(range(13))
    b = s.get(np.array([0, 12]))
    frame_ids = b["images"]["camera0"][:, :, 0, 0, 0]
    np.testing.assert_array_equal(frame_ids[0], [0, 0, 0, 0, 0])  # padded before frame 0
    np.testing.assert_array_equal(frame_ids[1], [8, 9, 10, 11, 12])
    raw = tr.action.unnormalize(b["action"][1, -1])[:, 0]
    np.testing.assert_allclose(raw, np.clip(np.arange(11, 27), 0, 19), atol=1e-4)  # edge-padded after
    np.testing.assert_array_equal(b["stage"][1].argmax(-1), [0, 1, 1, 1])  # frames 9..12
    np.testing.assert_array_equal(b["stage_prev"][1], [1, 0])  # label of frame 8
    np.testing.assert_array_equal(b["stage_prev"][0], [1, 0])  # initial stage prior
    b1, b2 = s.batch(0, 5, 8), s.batch(0, 5, 8)
    np.testing.assert_array_equal(b1["proprio"], b2["proprio"])
    np.testing.assert_array_equal(s.batch(0, 5, 8, shard=(1, 2))["proprio"], b1["proprio"][4:])


def test_stale_previous_stage(ramp_dataset):
    # stage_prev_lag=(p, k): with probability p the previous-stage input is the label 1..k frames further
    # back. Frames 0-9 are stage a, 10-19 stage b: only windows that start just after frame 10 can change.
    spec = WindowSpec(window=2, n_obs_steps=2, horizon=4, n_action_steps=2)
    tr = DataTransform.fit(ramp_dataset, [0], "none")
    s = WindowSampler(ramp_dataset, [0], spec, tr, stage_prev_lag=(1.0, 3))
    assert s.index[13].tolist() == [0, 13]
    # the window ending at t covers frames t-1, t; its previous-stage input is frame t-2-j's label
    b = s.get(np.array([13, 11, 12, 13, 13, 13]), np.array([0, 1, 1, 1, 2, 3]))
    np.testing.assert_array_equal(b["stage_prev"].argmax(-1), [1, 0, 0, 1, 0, 0])  # frames 11, 8, 9, 10, 9, 8
    np.testing.assert_array_equal(b["stage"][:, 0].argmax(-1), [1] * 6)  # the targets do not move
    lags = s.sample_lags(0, 7, 4096)
    assert set(np.unique(lags)) == {1, 2, 3}
    np.testing.assert_array_equal(lags, s.sample_lags(0, 7, 4096))  # a function of (seed, step): resumable
    half = WindowSampler(ramp_dataset, [0], spec, tr, stage_prev_lag=(0.5, 3)).sample_lags(0, 7, 4096)
    assert 0.45 < np.mean(half > 0) < 0.55
    off = WindowSampler(ramp_dataset, [0], spec, tr)
    assert not off.sample_lags(0, 7, 64).any()
    np.testing.assert_array_equal(off.batch(0, 3, 16)["stage_prev"],
                                  off.get(off.sample_indices(0, 3, 16))["stage_prev"])
    with pytest.raises(ValueError, match="stage_prev_lag_prob"):
        WindowSampler(ramp_dataset, [0], spec, tr, stage_prev_lag=(0.5, 0))


def test_skip_missed_actions_gives_the_weights_of_each_chunks_frames(tmp_path):
    ds = Dataset.create(tmp_path / "d", task="t", fps=10, stage_names=["a"], cameras={"camera0": (4, 4)})
    T = 12
    weight = np.ones(T, np.float32)
    weight[5:8] = 0  # a missed attempt at frames 5-7
    ds.append_episode(rgb={"camera0": np.zeros((T, 4, 4, 3), np.uint8)}, proprio=np.zeros((T, 7), np.float32),
                      action=np.zeros((T, 7), np.float32), labels=Labels.from_stages([0] * T, "sim"),
                      action_weight=weight)
    spec = WindowSpec(window=2, n_obs_steps=2, horizon=4, n_action_steps=2, diffusion_frames=2)
    tr = DataTransform.fit(ds, [0], "none")
    s = WindowSampler(ds, [0], spec, tr, skip_missed_actions=True)
    b = s.get(np.array([0, 6, 10]))
    # the chunk observed at frame f holds the actions of frames f-1 .. f+2 (edge-clipped)
    np.testing.assert_array_equal(b["action_weight"][1], [[1, 0, 0, 0], [0, 0, 0, 1]])  # frames 5 and 6
    np.testing.assert_array_equal(b["action_weight"][0], np.ones((2, 4)))
    assert b["action_weight"].shape == b["action"].shape[:3]
    assert "action_weight" not in WindowSampler(ds, [0], spec, tr).get(np.array([6]))  # off: every action trains


def test_sampler_requires_labels(tmp_path):
    ds = Dataset.create(tmp_path / "d", task="t", fps=10, stage_names=["a"], cameras={"camera0": (4, 4)})
    ds.append_episode(rgb={"camera0": np.zeros((3, 4, 4, 3), np.uint8)}, proprio=np.zeros((3, 7), np.float32),
                      action=np.zeros((3, 7), np.float32))
    tr = DataTransform.fit(ds, [0], "rot6d")
    with pytest.raises(Exception, match="episode_000000.*'stage' is missing"):
        WindowSampler(ds, [0], WindowSpec(2, 2, 16, 8), tr)
