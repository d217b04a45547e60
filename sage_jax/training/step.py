"""End-to-end loss (L = L_state + λ2 · L_diffusion) and the pure ``train_step``.

Per window: the vision encoder runs batched over every frame, the state transition is
scanned over the L window frames (teacher forcing or scheduled sampling), and the
noise predictor is trained on the last ``diffusion_frames`` frames, conditioned on m_t,
or on e_t with probability p_drop (classifier-free guidance training).

With ``vision_grad_frames`` = k > 0 the encoder's gradient comes from the last k frames of each
sample only (`encode_window`): the earlier frames are encoded with the same weights, but as constants
of the backward pass, like truncated backpropagation through time. The losses are unchanged; on a CPU
the encoder's backward pass is most of a SAGE step (configs/sim_cpu.py).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax

from sage_jax.models import diffusion
from sage_jax.models.sage import SAGE, encode_frames, epsilon, stack_observation_steps, transition_fn
from sage_jax.models.state_transition import state_loss, state_recurrence
from sage_jax.training import images as image_ops
from sage_jax.training.optimizer import ema_decay, ema_update
from sage_jax.training.state import TrainState


@dataclasses.dataclass(frozen=True)
class LossConfig:
    crop: int
    lambda2: float = 1.0
    p_drop: float = 0.2
    state_input: str = "scheduled_sampling"  # or "teacher_forcing"
    scheduled_sampling_max: float = 0.5
    scheduled_sampling_ramp_steps: int = 1000
    ema_power: float = 0.75
    ema_max: float = 0.9999
    prediction_type: str = "epsilon"  # the denoiser's target: 'epsilon' (noise) or 'sample' (x0)
    vision_grad_frames: int = 0  # last frames of a sample whose images train the encoder (0 = all)

    def __post_init__(self):
        if self.state_input not in ("scheduled_sampling", "teacher_forcing"):
            raise ValueError(f"train.state_input={self.state_input!r}: expected 'scheduled_sampling' or 'teacher_forcing'")
        if self.vision_grad_frames < 0:
            raise ValueError(f"train.vision_grad_frames={self.vision_grad_frames}: expected 0 (every frame) or a "
                             f"number of last frames >= 1")


def prepare_images(batch_images, rng, crop: int, train: bool):
    out = {}
    for i, (cam, img) in enumerate(sorted(batch_images.items())):
        img = image_ops.to_float(img)
        out[cam] = image_ops.random_crop(jax.random.fold_in(rng, i), img, crop) if train else image_ops.center_crop(img, crop)
    return out


def encode_window(model: SAGE, params, images, proprio, grad_frames: int = 0):
    """`encode_frames` over a sample's frames [B, F, ...] -> [B, F, F_frame], the encoder's gradient taken
    through the last ``grad_frames`` frames only (0 or >= F: through all).

    The earlier frames go through a second call of the encoder with ``stop_gradient`` weights, so the
    backward pass has only the last frames' convolutions to differentiate (one call with a
    ``stop_gradient`` on part of its output would still run the backward over every image). Their
    features, and everything downstream of them (the state recurrence, its losses), are unchanged.
    """
    f = proprio.shape[1]
    if grad_frames <= 0 or grad_frames >= f:
        return encode_frames(model, params, images, proprio)
    cut = f - grad_frames
    early = encode_frames(model, jax.lax.stop_gradient(params), {c: v[:, :cut] for c, v in images.items()},
                          proprio[:, :cut])
    late = encode_frames(model, params, {c: v[:, cut:] for c, v in images.items()}, proprio[:, cut:])
    return jnp.concatenate([early, late], axis=1)


def scheduled_sampling_prob(step, cfg: LossConfig):
    if cfg.state_input == "teacher_forcing":
        return jnp.float32(0.0)
    ramp = jnp.clip(step.astype(jnp.float32) / max(cfg.scheduled_sampling_ramp_steps, 1), 0.0, 1.0)
    return cfg.scheduled_sampling_max * ramp


def compute_loss(params, batch, rng, step, *, model: SAGE, schedule: diffusion.Schedule, cfg: LossConfig,
                 train: bool = True):
    spec = model.spec
    k_crop, k_ss, k_drop, k_noise, k_t = jax.random.split(rng, 5)
    images = prepare_images(batch["images"], k_crop, cfg.crop, train)
    frames = encode_window(model, params, images, batch["proprio"], cfg.vision_grad_frames if train else 0)
    e = stack_observation_steps(frames, spec.n_obs_steps)  # [B, L, D]
    b, length, d = e.shape
    n_diff = batch["action"].shape[1]
    metrics = {}
    if spec.use_state:
        own = jax.random.bernoulli(k_ss, scheduled_sampling_prob(step, cfg), (b, length)) if train else None
        m, logits, _ = state_recurrence(transition_fn(model, params), e, batch["stage_prev"], batch["stage"], own)
        l_state = state_loss(logits, batch["stage"])
        drop = jax.random.bernoulli(k_drop, cfg.p_drop, (b, n_diff, 1)) if train else jnp.zeros((b, n_diff, 1), bool)
        cond = jnp.where(drop, e[:, -n_diff:], m[:, -n_diff:])
        metrics["state_loss"] = l_state
        metrics["stage_accuracy"] = jnp.mean(jnp.argmax(logits, -1) == jnp.argmax(batch["stage"], -1))
    else:
        l_state = jnp.float32(0.0)
        cond = e[:, -n_diff:]
    if not spec.use_diffusion:
        metrics.update(loss=l_state, diffusion_loss=jnp.float32(0.0))
        return l_state, metrics
    actions = batch["action"].reshape((b * n_diff,) + batch["action"].shape[2:])
    noise = jax.random.normal(k_noise, actions.shape, actions.dtype)
    timesteps = jax.random.randint(k_t, (actions.shape[0],), 0, schedule.num_train_timesteps)
    noisy = diffusion.add_noise(schedule, actions, noise, timesteps)
    out = epsilon(model, params, noisy, timesteps, cond.reshape(b * n_diff, d))
    weight = batch.get("action_weight")  # [B, n_diff, horizon] with train.skip_missed_actions, else absent
    l_diff = diffusion_loss(out, diffusion.denoiser_target(cfg.prediction_type, actions, noise),
                            None if weight is None else weight.reshape(actions.shape[:2]))
    loss = l_state + cfg.lambda2 * l_diff
    metrics.update(loss=loss, diffusion_loss=l_diff)
    return loss, metrics


def diffusion_loss(output, target, weight=None):
    """The denoiser's squared error (DESIGN §4, L_diffusion), averaged over the chunk's actions and their
    dimensions; with ``weight`` [N, horizon] a weighted mean over the actions (weight 0: the action trains
    nothing; a batch with no weight at all gives 0)."""
    err = (output - target) ** 2
    if weight is None:
        return jnp.mean(err)
    weight = weight.astype(err.dtype)
    return jnp.sum(jnp.mean(err, axis=-1) * weight) / jnp.maximum(jnp.sum(weight), 1.0)


def make_train_step(model: SAGE, schedule: diffusion.Schedule, tx: optax.GradientTransformation, cfg: LossConfig,
                    lr_schedule=None):
    """Returns the pure ``train_step(state, batch, rng) -> (state, metrics)`` (jit it with donation)."""

    def train_step(state: TrainState, batch, rng):
        step_rng = jax.random.fold_in(rng, state.step)
        grad_fn = jax.value_and_grad(compute_loss, has_aux=True)
        (_, metrics), grads = grad_fn(state.params, batch, step_rng, state.step, model=model, schedule=schedule, cfg=cfg)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        ema = (None if state.ema_params is None
               else ema_update(state.ema_params, params, ema_decay(state.step, cfg.ema_power, cfg.ema_max)))
        metrics["grad_norm"] = optax.tree.norm(grads)
        if lr_schedule is not None:
            metrics["lr"] = lr_schedule(state.step)
        return TrainState(state.step + 1, params, ema, opt_state), metrics

    return train_step
