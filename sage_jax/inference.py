"""Pure inference functions shared by the Policy, offline evaluation and auto-labeling.

`policy_step(params, carry, observation, rng) -> (carry, stage_probs, action_chunk)` is
DESIGN §4's one-step function: it encodes the newest frame, shifts it into the
observation history, advances the stage estimate and samples a guided action chunk.
`stage_step` is the same without the chunk (the stage advances on every frame; a
chunk is sampled only every n_action_steps). `episode_recurrence` runs the same
recurrence over a whole recorded episode with ``lax.scan`` (labeling, evaluation).
Everything is in normalised model space; `sage_jax.policy.Policy` converts.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Mapping

import jax
import jax.numpy as jnp

from sage_jax.models import diffusion
from sage_jax.models.sage import (SAGE, encode_frames, sample_actions, sample_actions_ensemble, stack_observation_steps,
                                  transition_fn)
from sage_jax.models.state_transition import state_recurrence
from sage_jax.policy_api import check_ensemble_combine
from sage_jax.training import images as image_ops


@dataclasses.dataclass(frozen=True)
class SamplingConfig:
    crop: int
    guidance_scale: float = 1.0
    guidance_min_noise: float = 0.0  # guide only the steps with t >= this share of the timesteps (0: all)
    inference_steps: int = 10
    sampler: str = "ddim"
    clip: bool = True
    initial_stage: int = 0
    prediction_type: str = "epsilon"  # what the denoiser outputs: 'epsilon' or 'sample' (x0)


def initial_carry(model: SAGE, batch: int = 1):
    s = model.spec
    return {
        "stage_probs": jnp.zeros((batch, s.num_stages), jnp.float32),
        "history": jnp.zeros((batch, s.n_obs_steps, s.frame_feature_dim), jnp.float32),
        "started": jnp.zeros((batch,), bool),
    }


def _prep(images: Mapping[str, jax.Array], crop: int):
    return {c: image_ops.center_crop(image_ops.to_float(v), crop) for c, v in images.items()}


def stage_step(model: SAGE, params, carry, observation, cfg: SamplingConfig, stage_override=None):
    """Advance the stage estimate by one frame.

    observation: {"images": {cam: uint8 [B, H, W, 3]}, "proprio": float [B, P]} (normalised proprio).
    stage_override: optional [B, K] probabilities used as ŝ_{t-1} where its rows sum to > 0
      (state injection); rows of zeros keep the model's own estimate.
    Returns (carry, stage_probs [B, K], m [B, D], e [B, D]).
    """
    s = model.spec
    images = {c: v[:, None] for c, v in _prep(observation["images"], cfg.crop).items()}
    feat = encode_frames(model, params, images, observation["proprio"][:, None])[:, 0]  # [B, F]
    started = carry["started"]
    # Edge padding at the first frame, exactly like the training sampler: the history is the first frame repeated.
    history = jnp.where(started[:, None, None], jnp.concatenate([carry["history"][:, 1:], feat[:, None]], 1),
                        jnp.repeat(feat[:, None], s.n_obs_steps, 1))
    e = history.reshape(history.shape[0], -1)
    b = e.shape[0]
    if not s.use_state:
        probs = jnp.full((b, s.num_stages), 1.0 / s.num_stages)
        return {"stage_probs": probs, "history": history, "started": jnp.ones_like(started)}, probs, e, e
    prior = jax.nn.one_hot(jnp.full((b,), cfg.initial_stage), s.num_stages)
    prev = jnp.where(started[:, None], carry["stage_probs"], prior)
    if stage_override is not None:
        prev = jnp.where(jnp.sum(stage_override, -1, keepdims=True) > 0, stage_override, prev)
    m, logits = model.apply({"params": params}, prev, e, method=SAGE.transition)
    probs = jax.nn.softmax(logits, -1)
    return {"stage_probs": probs, "history": history, "started": jnp.ones_like(started)}, probs, m, e


def policy_step(model: SAGE, schedule: diffusion.Schedule, params, carry, observation, rng, cfg: SamplingConfig,
                stage_override=None):
    """(carry, observation, rng) -> (carry, stage_probs [B, K], action_chunk [B, horizon, A]) with CFG."""
    carry, probs, m, e = stage_step(model, params, carry, observation, cfg, stage_override)
    agnostic = e if model.spec.use_state else None
    chunk = sample_actions(model, params, schedule, m, agnostic, rng, guidance_scale=cfg.guidance_scale,
                           num_inference_steps=cfg.inference_steps, sampler=cfg.sampler, clip=cfg.clip,
                           prediction_type=cfg.prediction_type, guidance_min_noise=cfg.guidance_min_noise)
    return carry, probs, chunk


def ensemble_stage_step(model: SAGE, member_params, carries, observation, cfg: SamplingConfig, stage_override=None):
    """`stage_step` of each member of a seed ensemble (a tuple of K parameter trees of one architecture,
    and their K carries): every member keeps its own stage estimate from its own encoder.
    Returns (carries, mean stage_probs [B, K_stages], per-member m, per-member e)."""
    outs = [stage_step(model, p, c, observation, cfg, stage_override) for p, c in zip(member_params, carries)]
    probs = sum((o[1] for o in outs[1:]), outs[0][1]) / len(outs)
    return tuple(o[0] for o in outs), probs, tuple(o[2] for o in outs), tuple(o[3] for o in outs)


def medoid_chunk(chunks):
    """The members' chunks [K, B, T, A] -> [B, T, A]: per row, the chunk with the least summed distance to the
    others (a vote: where most members head for one block, one of their chunks, never a blend of two modes)."""
    d = jnp.sqrt(jnp.sum((chunks[:, None] - chunks[None]) ** 2, axis=(-2, -1)))  # [K, K, B]
    best = jnp.argmin(jnp.sum(d, axis=1), axis=0)  # [B]
    return jnp.take_along_axis(chunks, best[None, :, None, None], axis=0)[0]


def ensemble_policy_step(model: SAGE, schedule: diffusion.Schedule, member_params, carries, observation, rng,
                         cfg: SamplingConfig, stage_override=None, combine: str = "mean_epsilon"):
    """`policy_step` of a seed ensemble: the members' stage estimates advance apart, and the chunk is either
    sampled once from the mean of their ε (``combine="mean_epsilon"``, `sample_actions_ensemble`) or sampled
    by each member from one x_T and voted on (``"medoid"``, `medoid_chunk`).
    Returns (carries, mean stage_probs, chunk)."""
    check_ensemble_combine(combine)
    carries, probs, ms, es = ensemble_stage_step(model, member_params, carries, observation, cfg, stage_override)
    agnostic = es if model.spec.use_state else None
    sample = functools.partial(sample_actions_ensemble, model, schedule=schedule, rng=rng,
                               guidance_scale=cfg.guidance_scale, num_inference_steps=cfg.inference_steps,
                               sampler=cfg.sampler, clip=cfg.clip, prediction_type=cfg.prediction_type,
                               guidance_min_noise=cfg.guidance_min_noise)
    if combine == "mean_epsilon":
        return carries, probs, sample(member_params, member_cond_state=ms, member_cond_agnostic=agnostic)
    chunks = [sample((p,), member_cond_state=(m,), member_cond_agnostic=None if agnostic is None else (e,))
              for p, m, e in zip(member_params, ms, agnostic or ms)]
    return carries, probs, medoid_chunk(jnp.stack(chunks))


ENCODE_CHUNK = 128  # frames per encoder call in whole-episode passes


def encode_frames_chunked(model: SAGE, params, images: Mapping[str, jax.Array], proprio, crop: int,
                          chunk: int = ENCODE_CHUNK):
    """`encode_frames` of uint8 frames {cam: [B, T, H, W, 3]}, [B, T, P] -> [B, T, F], cropped and run
    ``chunk`` frames at a time (``lax.map``), the last chunk padded. Same result as one call; on a CPU the
    smaller activations stay in cache (label apply, 8 episodes a call: 5,575 against 4,695 frames/s)."""
    b, t = proprio.shape[:2]
    n = b * t
    if n <= chunk:
        return encode_frames(model, params, _prep(images, crop), proprio)
    n_chunks = -(-n // chunk)
    extra = n_chunks * chunk - n

    def split(x):
        x = x.reshape((n,) + x.shape[2:])
        x = jnp.concatenate([x, jnp.zeros((extra,) + x.shape[1:], x.dtype)]) if extra else x
        return x.reshape((n_chunks, chunk) + x.shape[1:])

    def one(args):
        imgs, prop = args
        return encode_frames(model, params, _prep({c: v[None] for c, v in imgs.items()}, crop), prop[None])[0]

    out = jax.lax.map(one, ({c: split(v) for c, v in images.items()}, split(proprio)))
    return out.reshape((n_chunks * chunk,) + out.shape[2:])[:n].reshape(b, t, -1)


def episode_recurrence(model: SAGE, params, images: Mapping[str, jax.Array], proprio, cfg: SamplingConfig):
    """Stage estimates over whole episodes with the model's own recurrence (no labels).

    images {cam: uint8 [B, T, H, W, 3]}, proprio [B, T, P] (normalised) ->
    (stage_probs [B, T, K], m [B, T, D], e [B, T, D]).
    """
    s = model.spec
    pad = s.n_obs_steps - 1
    frames = encode_frames_chunked(model, params, images, proprio, cfg.crop)  # [B, T, F]
    frames = jnp.concatenate([jnp.repeat(frames[:, :1], pad, 1), frames], 1) if pad else frames
    e = stack_observation_steps(frames, s.n_obs_steps)
    b = e.shape[0]
    if not s.use_state:
        return jnp.full(e.shape[:2] + (s.num_stages,), 1.0 / s.num_stages), e, e
    prior = jax.nn.one_hot(jnp.full((b,), cfg.initial_stage), s.num_stages)
    m, logits, _ = state_recurrence(transition_fn(model, params), e, prior)
    return jax.nn.softmax(logits, -1), m, e
