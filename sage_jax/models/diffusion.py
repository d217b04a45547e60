"""Diffusion schedule, forward noising, DDPM/DDIM samplers, classifier-free guidance.

Formulas follow DDPM (Ho et al. 2020) and DDIM (Song et al. 2021) as configured by
Diffusion Policy: ``squaredcos_cap_v2`` betas, ε prediction (or x0 prediction, ``prediction_type="sample"``,
converted to ε before the samplers and the guidance), x0 clipped to [-1, 1],
DDPM ``fixed_small`` variance, DDIM with eta = 0, ``set_alpha_to_one`` and no step offset.
Every sampler is a ``lax.scan`` over the reverse timesteps carrying (x, rng).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np
import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class Schedule:
    """Per-timestep constants (float32 arrays of length num_train_timesteps)."""

    betas: jax.Array
    alphas: jax.Array
    alphas_cumprod: jax.Array

    @property
    def num_train_timesteps(self) -> int:
        return int(self.betas.shape[0])


def squaredcos_cap_v2_betas(num_train_timesteps: int, max_beta: float = 0.999) -> np.ndarray:
    """β_i = min(1 − ᾱ(t_{i+1}) / ᾱ(t_i), max_beta), ᾱ(t) = cos²((t + 0.008)/1.008 · π/2), t_i = i/N."""
    def alpha_bar(t):
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
    n = num_train_timesteps
    return np.array([min(1 - alpha_bar((i + 1) / n) / alpha_bar(i / n), max_beta) for i in range(n)], np.float64)


def make_schedule(num_train_timesteps: int = 100, beta_schedule: str = "squaredcos_cap_v2") -> Schedule:
    if beta_schedule == "squaredcos_cap_v2":
        betas = squaredcos_cap_v2_betas(num_train_timesteps)
    elif beta_schedule == "linear":
        betas = np.linspace(1e-4, 0.02, num_train_timesteps, dtype=np.float64)
    else:
        raise ValueError(f"diffusion.beta_schedule={beta_schedule!r}: expected 'squaredcos_cap_v2' or 'linear'")
    alphas = 1.0 - betas
    return Schedule(jnp.asarray(betas, jnp.float32), jnp.asarray(alphas, jnp.float32),
                    jnp.asarray(np.cumprod(alphas), jnp.float32))


def add_noise(schedule: Schedule, x0, noise, timesteps):
    """Forward process q(x_k | x_0): x_k = √ᾱ_k x_0 + √(1 − ᾱ_k) ε."""
    abar = schedule.alphas_cumprod[timesteps].reshape((-1,) + (1,) * (x0.ndim - 1))
    return jnp.sqrt(abar) * x0 + jnp.sqrt(1.0 - abar) * noise


PREDICTION_TYPES = ("epsilon", "sample")


def check_prediction_type(prediction_type: str) -> str:
    if prediction_type not in PREDICTION_TYPES:
        raise ValueError(f"diffusion.prediction_type={prediction_type!r}: expected one of {PREDICTION_TYPES}")
    return prediction_type


def prediction_type_of(diffusion_config) -> str:
    """``diffusion.prediction_type`` of a config section (ConfigDict or the checkpoint's JSON dict), checked;
    checkpoints written before the option existed are 'epsilon'."""
    return check_prediction_type(str(diffusion_config.get("prediction_type", "epsilon")))


def denoiser_target(prediction_type: str, x0, noise):
    """What the denoiser regresses: the noise ε (DDPM's parameterisation) or the clean chunk x0 ("sample")."""
    return noise if check_prediction_type(prediction_type) == "epsilon" else x0


def epsilon_from_output(schedule: Schedule, prediction_type: str, x, output, t):
    """The denoiser's output as ε: itself for "epsilon"; for "sample" (output = x̂0),
    ε = (x_k − √ᾱ_k x̂0) / √(1 − ᾱ_k), so the samplers and the guidance below stay in ε."""
    if check_prediction_type(prediction_type) == "epsilon":
        return output
    abar = schedule.alphas_cumprod[t]
    abar = jnp.reshape(abar, jnp.shape(abar) + (1,) * (x.ndim - jnp.ndim(abar)))
    return (x - jnp.sqrt(abar) * output) / jnp.sqrt(jnp.maximum(1.0 - abar, 1e-12))


def guided_epsilon(eps_state, eps_agnostic, guidance_scale):
    """Classifier-free guidance (SAGE): ε̃ = ε(m_t) + w (ε(m_t) − ε(e_t))."""
    return eps_state + guidance_scale * (eps_state - eps_agnostic)


def ensemble_epsilon(member_eps):
    """A seed ensemble's ε at one denoising step: the mean of its K members' (guided) ε, ε̄ = (1/K) Σ_k ε̃_k.
    Not in the paper: several trainings of one model, to average out what a training seed decides. With
    one member, that member's ε itself (bit for bit); under x0 prediction the mean ε is the mean x̂0's."""
    member_eps = list(member_eps)
    if len(member_eps) == 1:
        return member_eps[0]
    return sum(member_eps[1:], member_eps[0]) / len(member_eps)


def guidance_at(t, guidance_scale: float, min_timestep: int):
    """The guidance scale w of the denoising step at timestep ``t``: w where t >= min_timestep, else 0
    (ε(m_t) alone). ``min_timestep = 0`` guides every step, as the paper does; a guidance interval
    (Kynkäänniemi et al., 2024) leaves the low-noise steps, which refine the chunk, unguided."""
    if min_timestep <= 0:
        return guidance_scale
    return jnp.where(t >= min_timestep, guidance_scale, 0.0)


def guidance_min_timestep(schedule: Schedule, guidance_min_noise: float) -> int:
    """The first guided timestep of `guidance_at` for a guidance interval given as a share of the
    training timesteps (0: every step; 0.5: the noisier half of the chain)."""
    if not 0.0 <= guidance_min_noise < 1.0:
        raise ValueError(f"guidance_min_noise: {guidance_min_noise}, expected 0 <= value < 1")
    return int(round(guidance_min_noise * schedule.num_train_timesteps))


def predict_x0(schedule: Schedule, x, eps, t, clip: bool = True):
    abar = schedule.alphas_cumprod[t]
    x0 = (x - jnp.sqrt(1.0 - abar) * eps) / jnp.sqrt(abar)
    return jnp.clip(x0, -1.0, 1.0) if clip else x0


def ddpm_step(schedule: Schedule, x, eps, t, noise, clip: bool = True):
    """One ancestral DDPM step x_t -> x_{t-1} with the 'fixed_small' posterior variance."""
    abar_t = schedule.alphas_cumprod[t]
    abar_prev = jnp.where(t > 0, schedule.alphas_cumprod[jnp.maximum(t - 1, 0)], 1.0)
    beta_t = schedule.betas[t]
    x0 = predict_x0(schedule, x, eps, t, clip)
    coef_x0 = jnp.sqrt(abar_prev) * beta_t / (1.0 - abar_t)
    coef_xt = jnp.sqrt(schedule.alphas[t]) * (1.0 - abar_prev) / (1.0 - abar_t)
    mean = coef_x0 * x0 + coef_xt * x
    variance = jnp.maximum(beta_t * (1.0 - abar_prev) / (1.0 - abar_t), 1e-20)
    return mean + jnp.where(t > 0, jnp.sqrt(variance), 0.0) * noise


def ddim_timesteps(num_train_timesteps: int, num_inference_steps: int) -> np.ndarray:
    """Descending timesteps (leading spacing, no offset): (arange(S) * (N // S))[::-1]."""
    if not 1 <= num_inference_steps <= num_train_timesteps:
        raise ValueError(f"diffusion.inference_steps={num_inference_steps}: expected 1..{num_train_timesteps}")
    ratio = num_train_timesteps // num_inference_steps
    return (np.arange(num_inference_steps) * ratio)[::-1].astype(np.int32)


def ddim_step(schedule: Schedule, x, eps, t, t_prev, clip: bool = True):
    """One deterministic DDIM step (eta = 0): x_prev = √ᾱ_prev x̂0 + √(1 − ᾱ_prev) ε; ᾱ_prev = 1 for t_prev < 0."""
    abar_prev = jnp.where(t_prev >= 0, schedule.alphas_cumprod[jnp.maximum(t_prev, 0)], 1.0)
    x0 = predict_x0(schedule, x, eps, t, clip)
    return jnp.sqrt(abar_prev) * x0 + jnp.sqrt(1.0 - abar_prev) * eps


EpsFn = Callable[..., jax.Array]  # (x [B, T, A], t scalar int[, step_input]) -> ε [B, T, A]


def ddpm_timesteps(num_train_timesteps: int) -> np.ndarray:
    """The ancestral sampler's timesteps, descending: N - 1, ..., 0."""
    return np.arange(num_train_timesteps - 1, -1, -1, dtype=np.int32)


def _eps_call(eps_fn: EpsFn, x, t, step_input):
    return eps_fn(x, t) if step_input is None else eps_fn(x, t, step_input)


def _step_inputs(prepare, ts: np.ndarray):
    return None if prepare is None else prepare(ts)


def sample_ddim(schedule: Schedule, eps_fn: EpsFn, x_init, num_inference_steps: int, clip: bool = True,
                prepare=None):
    """Reverse DDIM chain as a lax.scan from x_T = x_init.

    prepare: optional ``prepare(timesteps) -> pytree | None``, called once with the chain's timesteps
    (`ddim_timesteps`, a NumPy array [S]) to precompute per-step inputs of the denoiser with a leading
    axis S; each step's slice is then passed as ``eps_fn(x, t, step_input)``.
    """
    ts = ddim_timesteps(schedule.num_train_timesteps, num_inference_steps)
    ratio = schedule.num_train_timesteps // num_inference_steps
    step_inputs = _step_inputs(prepare, ts)
    ts = jnp.asarray(ts)

    def body(x, step):
        t, step_input = step
        eps = _eps_call(eps_fn, x, t, step_input)
        return ddim_step(schedule, x, eps, t, t - ratio, clip), None

    x, _ = jax.lax.scan(body, x_init, (ts, step_inputs))
    return x


def sample_ddpm(schedule: Schedule, eps_fn: EpsFn, x_init, rng, clip: bool = True, prepare=None):
    """Ancestral DDPM over all training timesteps as a lax.scan carrying (x, rng); ``prepare`` as in
    `sample_ddim`, with `ddpm_timesteps`."""
    ts = ddpm_timesteps(schedule.num_train_timesteps)
    step_inputs = _step_inputs(prepare, ts)
    ts = jnp.asarray(ts)

    def body(carry, step):
        x, key = carry
        t, step_input = step
        key, sub = jax.random.split(key)
        eps = _eps_call(eps_fn, x, t, step_input)
        x = ddpm_step(schedule, x, eps, t, jax.random.normal(sub, x.shape, x.dtype), clip)
        return (x, key), None

    (x, _), _ = jax.lax.scan(body, (x_init, rng), (ts, step_inputs))
    return x
