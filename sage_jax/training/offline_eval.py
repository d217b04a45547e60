"""Held-out scores without a simulator: stage accuracy of the free-running recurrence
and the error of sampled action chunks against the demonstrations."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sage_jax.data.action_frame import chunk_frames
from sage_jax.data.dataset import Dataset
from sage_jax.data.transforms import DataTransform
from sage_jax.inference import SamplingConfig, episode_recurrence
from sage_jax.models import diffusion
from sage_jax.models.sage import sample_actions


def sampling_config_from(config) -> SamplingConfig:
    d = config.diffusion
    return SamplingConfig(crop=int(config.data.crop), guidance_scale=float(d.guidance_scale),
                          guidance_min_noise=float(d.get("guidance_min_noise", 0.0)),
                          inference_steps=int(d.inference_steps), sampler=str(d.sampler),
                          clip=bool(d.clip_sample), initial_stage=int(config.data.initial_stage),
                          prediction_type=diffusion.prediction_type_of(d))


_CACHE: dict = {}


def _compiled(model, schedule, cfg: SamplingConfig):
    key = (model.spec, id(schedule), cfg)
    if key not in _CACHE:
        _CACHE[key] = _build(model, schedule, cfg)
    return _CACHE[key]


def _build(model, schedule, cfg: SamplingConfig):
    recurrence = jax.jit(lambda p, i, q: episode_recurrence(model, p, i, q, cfg))
    sample = jax.jit(lambda p, mm, ee, r: sample_actions(
        model, p, schedule, mm, ee, r, guidance_scale=cfg.guidance_scale,
        num_inference_steps=cfg.inference_steps, sampler=cfg.sampler, clip=cfg.clip,
        prediction_type=cfg.prediction_type, guidance_min_noise=cfg.guidance_min_noise))
    return recurrence, sample


def pad_to_bucket(x, length: int, axis: int = 0):
    """Edge-pad the time axis to ``length`` (the recurrence is causal, so padding never changes earlier frames)."""
    pad = length - x.shape[axis]
    if pad <= 0:
        return x
    widths = [(0, 0)] * x.ndim
    widths[axis] = (0, pad)
    return np.pad(x, widths, mode="edge")


def bucket(length: int, multiple: int = 32) -> int:
    return -(-length // multiple) * multiple


def episode_predictions(model, schedule, params, episode, transform: DataTransform, cfg: SamplingConfig,
                        frames=None, rng=None):
    """Run one episode: stage probs [T, K] and, for ``frames``, sampled chunks (normalised) [len, horizon, A]
    beside the expert chunks (normalised)."""
    s = model.spec
    recurrence, sample = _compiled(model, schedule, cfg)
    T = episode.length
    tb = bucket(T)
    images = {c: jnp.asarray(pad_to_bucket(np.asarray(episode.rgb[c]), tb))[None] for c in s.cameras}
    proprio = jnp.asarray(pad_to_bucket(transform.proprio_in(episode.proprio), tb))[None]
    probs, m, e = recurrence(params, images, proprio)
    out = {"stage_probs": np.asarray(probs[0, :T])}
    if frames is not None and len(frames):
        frames = np.asarray(frames)
        idx = chunk_frames(frames, s.n_obs_steps, s.horizon, T)
        out["expert_chunks"] = transform.action_in(np.asarray(episode.action)[idx], np.asarray(episode.proprio)[frames])
        agn = e[0, frames] if s.use_state else None
        rng = jax.random.PRNGKey(0) if rng is None else rng
        out["sampled_chunks"] = np.asarray(sample(params, m[0, frames], agn, rng))
    return out


def evaluate_offline(model, schedule, params, dataset: Dataset, episodes, transform: DataTransform, config) -> dict:
    cfg = sampling_config_from(config)
    correct = total = 0
    errors = []
    rng = jax.random.PRNGKey(int(config.seed) + 1)
    for n, i in enumerate(episodes):
        ep = dataset.load_episode(int(i))
        frames = np.linspace(0, ep.length - 1, 8).astype(int)
        out = episode_predictions(model, schedule, params, ep, transform, cfg, frames, jax.random.fold_in(rng, n))
        labels = dataset.read_labels(int(i))
        if labels is not None and model.spec.use_state:
            correct += int(np.sum(np.argmax(out["stage_probs"], -1) == labels.stage))
            total += ep.length
        errors.append(np.mean((out["sampled_chunks"] - out["expert_chunks"]) ** 2))
    scores = {"held_out_episodes": len(episodes), "action_mse": float(np.mean(errors))}
    if total:
        scores["stage_accuracy"] = correct / total
    return scores
