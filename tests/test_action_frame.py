"""Relative action frame (UMI): pose algebra, the normaliser fit, the sampler's chunks, checkpoint JSON."""

import numpy as np
import pytest

from sage_jax.data import action_frame as frames
from sage_jax.data import rotation as rot
from sage_jax.data.dataset import Dataset, Labels
from sage_jax.data.sampler import WindowSampler, WindowSpec
from sage_jax.data.transforms import DataTransform

R_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def _pose(pos, r, width=0.0):
    return np.concatenate([pos, rot.matrix_to_axis_angle(r), [width]]).astype(np.float32)


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_relative_round_trip_and_identity():
    rng = np.random.default_rng(0)
    ref = np.concatenate([rng.normal(size=(5, 3)), rng.normal(size=(5, 3)), rng.uniform(size=(5, 1))], -1)
    act = np.concatenate([rng.normal(size=(5, 16, 3)), rng.normal(size=(5, 16, 3)), rng.uniform(size=(5, 16, 1))], -1)
    back = frames.to_absolute(frames.to_relative(act, ref), ref)
    np.testing.assert_allclose(back[..., :3], act[..., :3], atol=1e-5)
    np.testing.assert_allclose(rot.axis_angle_to_matrix(back[..., 3:6]), rot.axis_angle_to_matrix(act[..., 3:6]),
                               atol=1e-5)
    np.testing.assert_allclose(back[..., 6], act[..., 6])  # the gripper stays absolute
    self_rel = frames.to_relative(ref[:, None], ref)
    np.testing.assert_allclose(self_rel[..., :6], 0.0, atol=1e-6)


def test_relative_is_the_tool_frame_and_yaw_invariant():
    """A button 5 cm ahead along base x and 20 cm below a down-pointing tool reads the same in the tool's
    frame whatever the arm's yaw, once the scene turns with it: what a wrist camera sees."""
    outs = []
    for yaw in (0.0, 0.3, -1.2):
        r = _rot_z(yaw) @ R_DOWN
        ref = _pose([-0.4, -0.1, 0.28], r)
        target = _pose(np.array([-0.4, -0.1, 0.08]) + _rot_z(yaw) @ [0.05, 0.0, 0.0], r)
        outs.append(frames.to_relative(target[None], ref)[0])
    for o in outs:
        np.testing.assert_allclose(o[:3], [0.0, 0.05, 0.20], atol=1e-6)  # tool x = base y, tool z = down
        np.testing.assert_allclose(o[3:6], 0.0, atol=1e-6)


def test_check_frame_errors():
    with pytest.raises(ValueError, match="data.action_frame='tool'.*expected one of"):
        frames.check_frame("tool", 7, 7)
    with pytest.raises(ValueError, match="needs 7-D proprio and actions.*proprio 4, actions 4"):
        frames.check_frame("relative", 4, 4)


@pytest.fixture
def moving_dataset(tmp_path):
    """The TCP moves along base y at a yaw of 0.5 rad; actions lead the TCP by 2 frames."""
    ds = Dataset.create(tmp_path / "d", task="t", fps=10, stage_names=["a", "b"], cameras={"camera0": (4, 4)})
    T = 30
    r = _rot_z(0.5) @ R_DOWN
    prop = np.stack([_pose([-0.4, -0.2 + 0.01 * t, 0.2 - 0.002 * t], r, 0.01 * (t % 3)) for t in range(T)])
    action = np.concatenate([prop[2:], np.repeat(prop[-1:], 2, 0)])
    ds.append_episode(rgb={"camera0": np.zeros((T, 4, 4, 3), np.uint8)}, proprio=prop, action=action,
                      labels=Labels.from_stages([0] * 15 + [1] * 15, "sim"))
    return ds, prop, action


def test_relative_transform_fit_and_sampler_chunks(moving_dataset):
    ds, prop, action = moving_dataset
    tr = DataTransform.fit(ds, [0], "rot6d", "relative", (2, 16))
    assert tr.action_frame == "relative"
    # relative positions span only the lead of the chunk, not the whole episode's travel
    assert np.all(tr.action.high[:3] - tr.action.low[:3] < 0.25)
    spec = WindowSpec(window=4, n_obs_steps=2, horizon=16, n_action_steps=8)
    s = WindowSampler(ds, [0], spec, tr)
    rows = np.arange(len(s))
    b = s.get(rows)
    for row, t in zip(rows, s.index[rows, 1]):
        chunk = tr.action_out(b["action"][row, -1], prop[t])
        want = action[frames.chunk_frames(t, 2, 16, len(prop))]
        np.testing.assert_allclose(chunk[:, :3], want[:, :3], atol=1e-5)
        np.testing.assert_allclose(chunk[:, 6], want[:, 6], atol=1e-6)
    with pytest.raises(ValueError, match="needs the reference TCP pose"):
        tr.action_out(b["action"][0, -1])
    again = DataTransform.from_json(tr.to_json())
    assert again.action_frame == "relative"
    np.testing.assert_allclose(again.action_in(action[:16], prop[0]), tr.action_in(action[:16], prop[0]))


def test_absolute_transform_ignores_reference_and_old_json_is_absolute(moving_dataset):
    ds, prop, action = moving_dataset
    tr = DataTransform.fit(ds, [0], "rot6d")
    np.testing.assert_allclose(tr.action_in(action, prop[5]), tr.action_in(action))
    old = tr.to_json()
    del old["action_frame"]  # a checkpoint written before the key existed
    assert DataTransform.from_json(old).action_frame == "absolute"
