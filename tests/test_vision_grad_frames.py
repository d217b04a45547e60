"""train.vision_grad_frames: the encoder learns from the last k frames of each window sample; the
earlier frames are encoded with the same weights as constants of the backward pass (training.step)."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sage_jax.models import diffusion
from sage_jax.models.sage import SAGE, ModelSpec, encode_frames, init_params
from sage_jax.training import step as step_lib

SPEC = ModelSpec(cameras=("camera0",), proprio_dim=5, action_dim=4, num_stages=3, n_obs_steps=2, horizon=8,
                 vision_widths=(8, 16), vision_blocks=(1, 1), stem_kernel=3, stem_pool=False, num_keypoints=4,
                 vision_feature_dim=8, state_hidden_dim=16, down_dims=(8, 16), step_embed_dim=8)
# the state transition network alone (the encoder's gradient from the state losses): a fraction of the
# compile time of the full loss
STATE_ONLY = dataclasses.replace(SPEC, use_diffusion=False)
B, WINDOW = 3, 4
FRAMES = WINDOW + SPEC.n_obs_steps - 1


def _batch():
    rng = np.random.default_rng(0)
    return {"images": {"camera0": jnp.asarray(rng.integers(0, 255, (B, FRAMES, 16, 16, 3), dtype=np.uint8))},
            "proprio": jnp.asarray(rng.normal(size=(B, FRAMES, SPEC.proprio_dim)).astype(np.float32)),
            "action": jnp.asarray(rng.uniform(-1, 1, (B, 1, SPEC.horizon, SPEC.action_dim)).astype(np.float32)),
            "stage": jnp.asarray(np.eye(3, dtype=np.float32)[rng.integers(0, 3, (B, WINDOW))]),
            "stage_prev": jnp.asarray(np.eye(3, dtype=np.float32)[rng.integers(0, 3, B)])}


@functools.lru_cache(maxsize=None)
def _loss_and_grads(cfg, spec=SPEC):
    model = SAGE(spec)
    params = jax.jit(lambda r: init_params(model, r, {"camera0": (16, 16, 3)}))(jax.random.PRNGKey(0))
    fn = lambda p: step_lib.compute_loss(p, _batch(), jax.random.PRNGKey(3), jnp.int32(500), model=model,  # noqa: E731
                                         schedule=diffusion.make_schedule(100), cfg=cfg)
    (loss, metrics), grads = jax.jit(jax.value_and_grad(fn, has_aux=True))(params)
    return loss, metrics, grads


def _assert_trees_close(a, b, tol=2e-4):
    # the encoder over 9 + 6 images instead of 15 adds up in another order: ~4e-5 of the largest entry
    # (relative to the tree's largest entry: some leaves, e.g. a bias before a GroupNorm, are ~1e-8 of it)
    scale = max(float(jnp.max(jnp.abs(x))) for x in jax.tree.leaves(a))
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(y, x, rtol=0, atol=tol * scale)


def test_last_frames_only_keeps_the_losses_and_the_other_gradients_and_cuts_the_encoders():
    full_cfg = step_lib.LossConfig(crop=0)
    cut_cfg = dataclasses.replace(full_cfg, vision_grad_frames=SPEC.n_obs_steps)
    loss0, m0, g0 = _loss_and_grads(full_cfg)
    loss1, m1, g1 = _loss_and_grads(cut_cfg)
    # the forward pass is the same computation
    np.testing.assert_allclose(loss1, loss0, rtol=1e-6)
    np.testing.assert_allclose(m1["state_loss"], m0["state_loss"], rtol=1e-6)
    np.testing.assert_allclose(m1["diffusion_loss"], m0["diffusion_loss"], rtol=1e-6)
    # the state transition and the noise predictor get the same gradients
    _assert_trees_close(g0["state_transition"], g1["state_transition"])
    _assert_trees_close(g0["noise_predictor"], g1["noise_predictor"])
    # the encoder's differs: the earlier frames' state losses no longer reach it
    v0, v1 = jax.tree.leaves(g0["vision_camera0"]), jax.tree.leaves(g1["vision_camera0"])
    assert max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(v0, v1)) > 1e-3 * max(
        float(jnp.max(jnp.abs(a))) for a in v0)
    assert max(float(jnp.max(jnp.abs(b))) for b in v1) > 0


def test_the_encoders_gradient_is_that_of_the_last_frames_features(monkeypatch):
    """Reference: one encoder call over every frame, its output held constant for the earlier frames."""
    cut_cfg = step_lib.LossConfig(crop=0, vision_grad_frames=SPEC.n_obs_steps)
    _, _, g_cut = _loss_and_grads(cut_cfg, STATE_ONLY)

    def reference(model, params, images, proprio, grad_frames):
        f = encode_frames(model, params, images, proprio)
        keep = FRAMES - SPEC.n_obs_steps
        return jnp.concatenate([jax.lax.stop_gradient(f[:, :keep]), f[:, keep:]], axis=1)

    monkeypatch.setattr(step_lib, "encode_window", reference)
    _, _, g_ref = _loss_and_grads.__wrapped__(step_lib.LossConfig(crop=0), STATE_ONLY)
    _assert_trees_close(g_ref, g_cut)


def test_every_frame_or_more_is_the_full_gradient():
    _, _, g0 = _loss_and_grads(step_lib.LossConfig(crop=0), STATE_ONLY)
    _, _, gk = _loss_and_grads(step_lib.LossConfig(crop=0, vision_grad_frames=FRAMES + 3), STATE_ONLY)
    _assert_trees_close(g0, gk, tol=1e-6)


def test_a_negative_count_names_the_key():
    with pytest.raises(ValueError, match="train.vision_grad_frames=-1"):
        step_lib.LossConfig(crop=0, vision_grad_frames=-1)


def test_the_config_field_reaches_the_loss_and_sim_cpu_sets_it_to_the_last_e_t():
    from configs_loader import load_config
    from sage_jax.training import builder

    c = load_config("sim_cpu.py")
    assert builder.loss_config_from(c).vision_grad_frames == c.model.n_obs_steps == 2
    c.train.vision_grad_frames = 0
    assert builder.loss_config_from(c).vision_grad_frames == 0
    assert builder.loss_config_from(load_config("sim_gpu.py")).vision_grad_frames == 0
