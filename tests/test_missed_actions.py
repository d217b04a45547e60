"""train.skip_missed_actions: the denoiser's loss weighted per action by the dataset's action_weight
(0 for a simulated expert's missed attempt), the state losses untouched (training.step.diffusion_loss)."""

import jax
import jax.numpy as jnp
import numpy as np

from sage_jax.models import diffusion
from sage_jax.models.sage import SAGE, ModelSpec, init_params
from sage_jax.training import step as step_lib

SPEC = ModelSpec(cameras=("camera0",), proprio_dim=5, action_dim=4, num_stages=3, n_obs_steps=2, horizon=8,
                 vision_widths=(8,), vision_blocks=(1,), stem_kernel=3, stem_pool=False, num_keypoints=4,
                 vision_feature_dim=8, state_hidden_dim=16, down_dims=(8, 16), step_embed_dim=8)
B, WINDOW = 3, 2
FRAMES = WINDOW + SPEC.n_obs_steps - 1


def test_weighted_diffusion_loss_averages_over_the_weighted_actions_only():
    rng = np.random.default_rng(0)
    out, target = rng.normal(size=(2, 4, 8, 3)).astype(np.float32)
    np.testing.assert_allclose(step_lib.diffusion_loss(out, target, np.ones((4, 8))),
                               step_lib.diffusion_loss(out, target), rtol=1e-6)
    w = np.ones((4, 8), np.float32)
    w[1, 2:6] = 0
    err = ((out - target) ** 2).mean(-1)
    np.testing.assert_allclose(step_lib.diffusion_loss(out, target, w), err[w > 0].mean(), rtol=1e-6)
    garbage = target.copy()
    garbage[1, 2:6] += 100.0  # a weight-0 action's error does not count, however large
    np.testing.assert_allclose(step_lib.diffusion_loss(out, garbage, w), step_lib.diffusion_loss(out, target, w),
                               rtol=1e-6)
    assert float(step_lib.diffusion_loss(out, target, np.zeros((4, 8)))) == 0.0


def test_weight_zero_chunks_train_the_state_transition_and_not_the_denoiser():
    rng = np.random.default_rng(1)
    batch = {"images": {"camera0": rng.integers(0, 255, (B, FRAMES, 16, 16, 3), dtype=np.uint8)},
             "proprio": rng.normal(size=(B, FRAMES, SPEC.proprio_dim)).astype(np.float32),
             "action": rng.uniform(-1, 1, (B, 1, SPEC.horizon, SPEC.action_dim)).astype(np.float32),
             "stage": np.eye(3, dtype=np.float32)[rng.integers(0, 3, (B, WINDOW))],
             "stage_prev": np.eye(3, dtype=np.float32)[rng.integers(0, 3, B)]}
    model = SAGE(SPEC)
    params = jax.jit(lambda r: init_params(model, r, {"camera0": (16, 16, 3)}))(jax.random.PRNGKey(0))
    cfg = step_lib.LossConfig(crop=0, p_drop=0.0)

    @jax.jit
    def grads(p, b):
        fn = lambda q: step_lib.compute_loss(q, b, jax.random.PRNGKey(3), jnp.int32(500), model=model,  # noqa: E731
                                             schedule=diffusion.make_schedule(100), cfg=cfg)
        return jax.value_and_grad(fn, has_aux=True)(p)

    # weights of ones against zeros: one compilation (a batch without the key is another program, ~35 s
    # here; that ones equal no weight is the loss's own test above)
    (_, m_ones), g_ones = grads(params, {**batch, "action_weight": np.ones((B, 1, SPEC.horizon), np.float32)})
    (loss_zero, m_zero), g_zero = grads(params, {**batch, "action_weight": np.zeros((B, 1, SPEC.horizon),
                                                                                    np.float32)})
    assert float(m_ones["diffusion_loss"]) > 0 and float(m_zero["diffusion_loss"]) == 0.0
    # the frames still train the state transition: the loss is the state loss alone, and it has a gradient
    np.testing.assert_allclose(m_zero["state_loss"], m_ones["state_loss"], rtol=1e-6)
    np.testing.assert_allclose(loss_zero, m_zero["state_loss"], rtol=1e-6)
    assert max(float(jnp.abs(x).max()) for x in jax.tree.leaves(g_zero["state_transition"])) > 0
    assert all(float(jnp.abs(x).max()) == 0 for x in jax.tree.leaves(g_zero["noise_predictor"]))
    assert max(float(jnp.abs(x).max()) for x in jax.tree.leaves(g_ones["noise_predictor"])) > 0
