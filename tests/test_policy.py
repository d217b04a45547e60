"""Policy: loads from a checkpoint alone, compiled ahead of time, checks its inputs, state injection."""

import numpy as np
import pytest

from sage_jax.policy import Policy


@pytest.fixture(scope="module")
def policy(trained_sage):
    return Policy.load(trained_sage)


def obs(ep, t):
    return {"rgb": {"camera0": np.asarray(ep.rgb["camera0"][t])}, "proprio": np.asarray(ep.proprio[t])}


def test_policy_runs_an_episode_in_stored_layout(policy, synthetic_dataset):
    ep = synthetic_dataset.load_episode(0)
    assert policy.spec.task == "synthetic_ambiguity" and policy.spec.num_stages == 3
    assert policy.spec.cameras["camera0"] == (32, 32, 3)
    policy.reset()
    out = policy.step(obs(ep, 0), sample_chunk=True)
    assert out.stage_probs.shape == (3,) and abs(out.stage_probs.sum() - 1) < 1e-5
    assert out.action_chunk.shape == (policy.spec.n_action_steps, 7) and np.all(np.isfinite(out.action_chunk))
    # the first action targets near the current position (same layout as the dataset: xyz, axis-angle, gripper)
    assert np.abs(out.action_chunk[0, :2] - ep.proprio[0, :2]).max() < 0.3
    for t in range(1, 5):
        assert policy.step(obs(ep, t), sample_chunk=False).action_chunk is None
    assert policy.robot_limits["max_linear_speed"] > 0


def test_policy_rejects_bad_observations(policy, synthetic_dataset):
    ep = synthetic_dataset.load_episode(0)
    with pytest.raises(ValueError, match="expected uint8\\[32, 32, 3\\]"):
        policy.step({"rgb": {"camera0": np.zeros((64, 64, 3), np.uint8)}, "proprio": ep.proprio[0]}, sample_chunk=False)
    with pytest.raises(ValueError, match="lacks camera 'camera0'"):
        policy.step({"rgb": {}, "proprio": ep.proprio[0]}, sample_chunk=False)
    with pytest.raises(ValueError, match="proprio.*expected \\(7,\\)"):
        policy.step({"rgb": {"camera0": ep.rgb["camera0"][0]}, "proprio": np.zeros(3)}, sample_chunk=False)
    with pytest.raises(ValueError, match="inject_stage=5"):
        policy.step(obs(ep, 0), sample_chunk=False, inject_stage=5)


def test_injected_stage_changes_the_action_at_an_ambiguous_frame(policy, synthetic_dataset):
    ep = synthetic_dataset.load_episode(1)
    t = int(np.flatnonzero(ep.info["ambiguous"])[-1])
    finals = []
    for stage in range(3):
        policy.reset()
        for u in range(t - 1):
            policy.step(obs(ep, u), sample_chunk=False, inject_stage=stage)
        out = policy.step(obs(ep, t), sample_chunk=True, inject_stage=stage)
        finals.append(out.action_chunk[-1, 0])  # x after n_action_steps
    # stage 0 heads for the left target, stage 2 for the right one
    assert finals[0] < finals[1] < finals[2], finals


def test_chunked_episode_encoder_equals_one_call(policy, synthetic_dataset):
    import jax.numpy as jnp
    from sage_jax.inference import _prep, encode_frames_chunked
    from sage_jax.models.sage import encode_frames

    ep = synthetic_dataset.load_episode(0)
    t = min(ep.length, 23)  # 2 x 23 = 46 frames: five chunks of 10, the last one padded
    images = {"camera0": jnp.asarray(np.stack([np.asarray(ep.rgb["camera0"][:t])] * 2))}
    proprio = jnp.asarray(np.stack([policy.transform.proprio_in(np.asarray(ep.proprio[:t]))] * 2), jnp.float32)
    crop = policy.sampling.crop
    whole = encode_frames(policy.model, policy.params, _prep(images, crop), proprio)
    chunked = encode_frames_chunked(policy.model, policy.params, images, proprio, crop, chunk=10)
    assert chunked.shape == whole.shape == (2, t, policy.model.spec.frame_feature_dim)
    np.testing.assert_allclose(np.asarray(chunked), np.asarray(whole), rtol=1e-5, atol=1e-5)
