"""Policy: loads from a checkpoint alone, compiled ahead of time, checks its inputs, state injection."""

import numpy as np
import pytest

from sage_jax.policy import Policy

# the tests on the trained_sage/trained_dp session fixtures run in one pytest-xdist worker, so that only one
# worker waits for the models' runs (tests/conftest.py; launch/test.sh runs the suite with --dist loadgroup)
pytestmark = pytest.mark.xdist_group("trained_models")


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


def test_bfloat16_weights_keep_the_stage_estimate_and_nearly_the_chunk(trained_sage, synthetic_dataset):
    import jax
    import jax.numpy as jnp

    exact = Policy.load(trained_sage, seed=7)
    fast = Policy.load(trained_sage, seed=7, weights_dtype="bfloat16")
    assert fast.weights_dtype == "bfloat16" and exact.weights_dtype == "float32"
    unet = [(p[-1].key, v) for p, v in jax.tree_util.tree_leaves_with_path(fast.params["noise_predictor"])]
    trained = [(p[-1].key, v) for p, v in jax.tree_util.tree_leaves_with_path(exact.params["noise_predictor"])]
    inference_layout = ("kernel_t", "even_t", "odd_t")
    conv = [v for k, v in unet if k in inference_layout]
    # every conv kernel, and only those, in bfloat16, output channels first (ConvTranspose: two halves)
    count = lambda name, tree: sum(1 for k, _ in tree if k == name)  # noqa: E731
    n_conv = sum(1 for k, v in trained if k == "kernel" and v.ndim == 3)
    assert count("kernel_t", unet) + count("even_t", unet) == n_conv and count("even_t", unet) == count("odd_t", unet) > 0
    assert conv and all(v.dtype == jnp.bfloat16 and v.ndim == 2 for v in conv)
    assert sum(v.size for v in conv) == sum(v.size for k, v in trained if k == "kernel" and v.ndim == 3)
    assert not any(k == "kernel" and v.ndim == 3 for k, v in unet)
    assert all(v.dtype == jnp.float32 for k, v in unet if k not in inference_layout)  # Dense, GroupNorm, biases
    assert all(v.dtype == jnp.float32 for k, sub in fast.params.items() if k != "noise_predictor"
               for v in jax.tree.leaves(sub))
    ep = synthetic_dataset.load_episode(0)
    chunks = []
    for p in (exact, fast):
        p.reset()
        for t in range(3):
            p.step(obs(ep, t), sample_chunk=False)
        chunks.append(p.step(obs(ep, 3), sample_chunk=True))
    f32, bf16 = chunks
    # the stage estimate does not touch the noise predictor: identical
    np.testing.assert_allclose(bf16.stage_probs, f32.stage_probs, rtol=0, atol=1e-6)
    assert bf16.action_chunk.dtype == f32.action_chunk.dtype
    # the same noise, denoised with bfloat16 matmuls: within a few percent of the position range
    spread = np.ptp(np.asarray(ep.proprio[:, :3]), axis=0).max()
    assert np.abs(bf16.action_chunk[:, :3] - f32.action_chunk[:, :3]).max() < 0.05 * spread
    with pytest.raises(ValueError, match="weights_dtype='float16': expected one of float32, bfloat16, int8"):
        Policy.load(trained_sage, weights_dtype="float16")


def _chunk_after(policy, ep, t=3):
    policy.reset()
    for u in range(t):
        policy.step(obs(ep, u), sample_chunk=False)
    return policy.step(obs(ep, t), sample_chunk=True)


def test_int8_weights_keep_the_stage_estimate_and_nearly_the_chunk(trained_sage, synthetic_dataset, monkeypatch):
    import jax
    import jax.numpy as jnp
    from sage_jax.models import precision

    monkeypatch.setattr(precision, "INT8_MIN_SIZE", 0)  # this UNet's kernels are all below the default bound
    exact, fast = Policy.load(trained_sage, seed=7), Policy.load(trained_sage, seed=7, weights_dtype="int8")
    assert fast.weights_dtype == "int8"
    kernels = [v for p, v in jax.tree_util.tree_leaves_with_path(fast.params["noise_predictor"])
               if str(p[-1].key).endswith("_t")]
    assert kernels and all(v.dtype == jnp.int8 for v in kernels)
    ep = synthetic_dataset.load_episode(0)
    f32, int8 = _chunk_after(exact, ep), _chunk_after(fast, ep)
    np.testing.assert_allclose(int8.stage_probs, f32.stage_probs, rtol=0, atol=1e-6)
    spread = np.ptp(np.asarray(ep.proprio[:, :3]), axis=0).max()
    assert np.abs(int8.action_chunk[:, :3] - f32.action_chunk[:, :3]).max() < 0.1 * spread


def test_films_computed_before_the_denoising_loop_give_the_same_chunk(trained_sage, synthetic_dataset, monkeypatch):
    """sample_actions computes the UNet's FiLM vectors for all steps at once when they are small; the chunk
    is the one the step-by-step UNet gives."""
    from sage_jax.models import sage

    ep = synthetic_dataset.load_episode(0)
    before = _chunk_after(Policy.load(trained_sage, seed=7), ep)
    monkeypatch.setattr(sage, "FILM_PRECOMPUTE_MAX_BYTES", 0)
    per_step = _chunk_after(Policy.load(trained_sage, seed=7), ep)
    np.testing.assert_allclose(before.action_chunk, per_step.action_chunk, rtol=1e-5, atol=1e-5)
