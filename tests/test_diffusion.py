"""Diffusion schedule, samplers and guidance against float64 NumPy written from the formulas."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sage_jax.models import diffusion


def numpy_cosine_betas(n):
    f = lambda t: math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2  # noqa: E731
    return np.array([min(1 - f((i + 1) / n) / f(i / n), 0.999) for i in range(n)])


def test_squaredcos_schedule_matches_formula():
    s = diffusion.make_schedule(100, "squaredcos_cap_v2")
    betas = numpy_cosine_betas(100)
    np.testing.assert_allclose(np.asarray(s.betas), betas, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(s.alphas_cumprod), np.cumprod(1 - betas), rtol=1e-5)
    assert float(s.betas[-1]) == pytest.approx(0.999)  # the cap binds at the last step
    assert np.all(np.diff(np.asarray(s.alphas_cumprod)) < 0)


def test_add_noise_is_forward_process():
    s = diffusion.make_schedule(100)
    x0 = jax.random.normal(jax.random.PRNGKey(0), (3, 16, 7))
    eps = jax.random.normal(jax.random.PRNGKey(1), (3, 16, 7))
    t = jnp.array([0, 50, 99])
    got = np.asarray(diffusion.add_noise(s, x0, eps, t), np.float64)
    abar = np.cumprod(1 - numpy_cosine_betas(100))[[0, 50, 99]][:, None, None]
    want = np.sqrt(abar) * np.asarray(x0, np.float64) + np.sqrt(1 - abar) * np.asarray(eps, np.float64)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("t,t_prev", [(90, 80), (40, 30), (0, -10)])
def test_ddim_step_matches_float64_numpy(t, t_prev):
    s = diffusion.make_schedule(100)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, 16, 7))
    eps = rng.normal(size=(2, 16, 7))
    abar = np.cumprod(1 - numpy_cosine_betas(100))
    a_t = abar[t]
    a_prev = abar[t_prev] if t_prev >= 0 else 1.0
    x0 = np.clip((x - np.sqrt(1 - a_t) * eps) / np.sqrt(a_t), -1, 1)
    want = np.sqrt(a_prev) * x0 + np.sqrt(1 - a_prev) * eps
    got = diffusion.ddim_step(s, jnp.asarray(x, jnp.float32), jnp.asarray(eps, jnp.float32), t, t_prev)
    np.testing.assert_allclose(np.asarray(got, np.float64), want, rtol=1e-4, atol=1e-4)


def test_ddpm_step_matches_float64_numpy():
    s = diffusion.make_schedule(100)
    rng = np.random.default_rng(1)
    x, eps, z = (rng.normal(size=(2, 16, 7)) for _ in range(3))
    betas = numpy_cosine_betas(100)
    abar = np.cumprod(1 - betas)
    for t in (60, 1):
        x0 = np.clip((x - np.sqrt(1 - abar[t]) * eps) / np.sqrt(abar[t]), -1, 1)
        mean = (np.sqrt(abar[t - 1]) * betas[t] / (1 - abar[t])) * x0 + \
               (np.sqrt(1 - betas[t]) * (1 - abar[t - 1]) / (1 - abar[t])) * x
        var = betas[t] * (1 - abar[t - 1]) / (1 - abar[t])
        want = mean + np.sqrt(var) * z
        got = diffusion.ddpm_step(s, *(jnp.asarray(a, jnp.float32) for a in (x, eps)), t, jnp.asarray(z, jnp.float32))
        np.testing.assert_allclose(np.asarray(got, np.float64), want, rtol=1e-4, atol=1e-4)


def test_ddim_timesteps_and_bad_count():
    np.testing.assert_array_equal(diffusion.ddim_timesteps(100, 10), [90, 80, 70, 60, 50, 40, 30, 20, 10, 0])
    with pytest.raises(ValueError, match="inference_steps"):
        diffusion.ddim_timesteps(100, 0)


def test_ddim_sampler_recovers_x0_with_oracle_epsilon():
    """With the exact ε of a fixed x0, the deterministic DDIM chain lands on x0."""
    s = diffusion.make_schedule(100)
    x0 = jnp.clip(jax.random.normal(jax.random.PRNGKey(2), (2, 16, 3)) * 0.3, -1, 1)
    abar = s.alphas_cumprod

    def eps_fn(x, t):
        return (x - jnp.sqrt(abar[t]) * x0) / jnp.sqrt(1 - abar[t])

    x_init = jax.random.normal(jax.random.PRNGKey(3), x0.shape)
    out = diffusion.sample_ddim(s, eps_fn, x_init, 10)
    np.testing.assert_allclose(np.asarray(out), np.asarray(x0), atol=1e-4)


def test_guided_epsilon():
    em, ee = jnp.array([1.0, 2.0]), jnp.array([0.5, 3.0])
    np.testing.assert_allclose(diffusion.guided_epsilon(em, ee, 0.0), em)
    np.testing.assert_allclose(diffusion.guided_epsilon(em, ee, 2.0), [2.0, 0.0])


def test_guidance_interval_guides_the_noisy_steps_and_the_last_ones_land_on_the_stage_prediction():
    """Two x0 oracles stand for the branches: the state branch answers x0_m, the agnostic one x0_e. Guided
    at every step, DDIM lands on x0_m + w (x0_m − x0_e), past the state branch's chunk (a block w times the
    distance between the branches' answers off); guided only at t >= 50, the unguided low-noise steps end
    on x0_m itself."""
    s = diffusion.make_schedule(100)
    x0_m = jnp.full((1, 16, 2), 0.2)
    x0_e = jnp.full((1, 16, 2), -0.1)
    w = 1.5

    def sample(min_noise):
        min_t = diffusion.guidance_min_timestep(s, min_noise)

        def eps_fn(x, t):
            em = diffusion.epsilon_from_output(s, "sample", x, x0_m, t)
            ee = diffusion.epsilon_from_output(s, "sample", x, x0_e, t)
            return diffusion.guided_epsilon(em, ee, diffusion.guidance_at(t, w, min_t))

        return np.asarray(jax.jit(lambda x: diffusion.sample_ddim(s, eps_fn, x, 10, clip=False))(
            jax.random.normal(jax.random.PRNGKey(0), x0_m.shape)))

    np.testing.assert_allclose(sample(0.0), x0_m + w * (x0_m - x0_e), atol=1e-4)  # 0.65: overshoots 0.2
    np.testing.assert_allclose(sample(0.5), x0_m, atol=1e-4)
    steps = diffusion.ddim_timesteps(100, 10)
    assert [float(diffusion.guidance_at(jnp.int32(t), w, 50)) for t in steps] == [w] * 5 + [0.0] * 5
    assert diffusion.guidance_min_timestep(s, 0.0) == 0 and diffusion.guidance_at(3, w, 0) == w
    for bad in (-0.1, 1.0):
        with pytest.raises(ValueError, match="guidance_min_noise: .* expected 0 <= value < 1"):
            diffusion.guidance_min_timestep(s, bad)


@pytest.mark.parametrize("t", [0, 37, 99])
def test_sample_prediction_converts_to_the_forward_noise(t):
    """prediction_type='sample': an output equal to the true x0 converts to exactly the ε that noised it
    (float64 NumPy from ε = (x_k − √ᾱ_k x0)/√(1 − ᾱ_k)); 'epsilon' passes the output through."""
    s = diffusion.make_schedule(100)
    x0 = np.random.default_rng(0).uniform(-1, 1, (3, 16, 4))
    noise = np.random.default_rng(1).normal(size=x0.shape)
    xt = diffusion.add_noise(s, jnp.asarray(x0, jnp.float32), jnp.asarray(noise, jnp.float32), jnp.full((3,), t))
    abar = float(s.alphas_cumprod[t])
    want = (np.asarray(xt, np.float64) - math.sqrt(abar) * x0) / math.sqrt(1 - abar)
    got = diffusion.epsilon_from_output(s, "sample", xt, jnp.asarray(x0, jnp.float32), t)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-3, atol=2e-3 if t == 0 else 2e-4)
    np.testing.assert_allclose(np.asarray(diffusion.epsilon_from_output(s, "epsilon", xt, got, t)), np.asarray(got))
    assert diffusion.denoiser_target("sample", 1.0, 2.0) == 1.0 and diffusion.denoiser_target("epsilon", 1.0, 2.0) == 2.0
    with pytest.raises(ValueError, match="prediction_type"):
        diffusion.denoiser_target("v", 1.0, 2.0)


def test_ddim_sampler_recovers_x0_with_an_oracle_x0_predictor():
    """The samplers run in ε: an x0-predicting denoiser that always answers the true x0 lands on it."""
    s = diffusion.make_schedule(100)
    x0 = jnp.clip(jax.random.normal(jax.random.PRNGKey(2), (2, 16, 3)) * 0.3, -1, 1)

    def eps_fn(x, t):
        return diffusion.epsilon_from_output(s, "sample", x, x0, t)

    out = diffusion.sample_ddim(s, eps_fn, jax.random.normal(jax.random.PRNGKey(3), x0.shape), 10)
    np.testing.assert_allclose(np.asarray(out), np.asarray(x0), atol=1e-4)
