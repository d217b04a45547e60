"""Config + dataset -> model spec, data transform, policy spec, loss config; and back
from a checkpoint's assets (so a checkpoint alone rebuilds the model)."""

from __future__ import annotations

import dataclasses

import numpy as np

from sage_jax.data.dataset import Dataset
from sage_jax.data.transforms import model_dim
from sage_jax.models import diffusion
from sage_jax.models.precision import check_matmul_dtype
from sage_jax.models.sage import ModelSpec
from sage_jax.policy_api import PolicySpec, check_sampling_overrides
from sage_jax.training.step import LossConfig


@dataclasses.dataclass(frozen=True)
class DatasetShapes:
    """What `model_spec_from_config` reads from a dataset, without one on disk (the benchmarks build the
    model for reference shapes). ``root`` names the stand-in in error messages."""

    cameras: dict
    proprio_dim: int
    action_dim: int
    num_stages: int
    root: str = "(no dataset: DatasetShapes)"


def model_spec_from_config(config, dataset: Dataset | DatasetShapes) -> ModelSpec:
    m = config.model
    crop = int(config.data.crop)
    for cam, (h, w, _) in dataset.cameras.items():
        if crop > min(h, w):
            raise ValueError(f"data.crop={crop} is larger than camera {cam!r} images ({h}x{w}) of {dataset.root}")
    if not m.use_state and not m.use_diffusion:
        raise ValueError("model.use_state=False and model.use_diffusion=False leaves nothing to train")
    if m.horizon % (2 ** (len(m.unet.down_dims) - 1)):
        raise ValueError(f"model.horizon={m.horizon} must be divisible by 2**(len(model.unet.down_dims)-1)")
    if not 1 <= m.n_action_steps <= m.horizon - m.n_obs_steps + 1:
        raise ValueError(f"model.n_action_steps={m.n_action_steps}: expected 1..horizon-n_obs_steps+1 "
                         f"({m.horizon - m.n_obs_steps + 1})")
    if int(m.vision.grid_channels) < 0:
        raise ValueError(f"model.vision.grid_channels={m.vision.grid_channels}: expected 0 (keypoints only) "
                         "or a positive number of channels")
    d = config.diffusion  # the sampling settings the checkpoint will carry (evaluation, run_robot)
    check_sampling_overrides(float(d.guidance_scale), int(d.inference_steps), prefix="diffusion.",
                             guidance_min_noise=float(d.guidance_min_noise))
    return ModelSpec(
        cameras=tuple(sorted(dataset.cameras)),
        proprio_dim=model_dim(dataset.proprio_dim, config.data.rotation),
        action_dim=model_dim(dataset.action_dim, config.data.rotation),
        num_stages=dataset.num_stages,
        n_obs_steps=int(m.n_obs_steps),
        horizon=int(m.horizon),
        use_state=bool(m.use_state),
        use_diffusion=bool(m.use_diffusion),
        vision_widths=tuple(int(x) for x in m.vision.widths),
        vision_blocks=tuple(int(x) for x in m.vision.blocks),
        stem_kernel=int(m.vision.stem_kernel),
        stem_stride=int(m.vision.stem_stride),
        stem_pool=bool(m.vision.stem_pool),
        num_keypoints=int(m.vision.num_keypoints),
        vision_feature_dim=int(m.vision.feature_dim),
        vision_grid_channels=int(m.vision.grid_channels),
        share_vision=bool(m.vision.share_across_cameras),
        vision_remat=bool(m.vision.remat),
        state_hidden_dim=int(m.state.hidden_dim),
        lambda1=float(m.state.lambda1),
        down_dims=tuple(int(x) for x in m.unet.down_dims),
        kernel_size=int(m.unet.kernel_size),
        n_groups=int(m.unet.n_groups),
        step_embed_dim=int(m.unet.step_embed_dim),
        matmul_dtype=check_matmul_dtype(str(m.matmul_dtype)),
    )


def model_spec_to_json(spec: ModelSpec) -> dict:
    return dataclasses.asdict(spec)


def model_spec_from_json(d) -> ModelSpec:
    return ModelSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def policy_spec_from(config, dataset: Dataset) -> PolicySpec:
    return PolicySpec(task=dataset.task, fps=dataset.fps, cameras={k: tuple(v) for k, v in dataset.cameras.items()},
                      proprio_dim=dataset.proprio_dim, action_dim=dataset.action_dim,
                      stage_names=tuple(dataset.stage_names), n_obs_steps=int(config.model.n_obs_steps),
                      n_action_steps=int(config.model.n_action_steps), horizon=int(config.model.horizon))


def loss_config_from(config) -> LossConfig:
    t = config.train
    return LossConfig(crop=int(config.data.crop), lambda2=float(t.lambda2), p_drop=float(config.diffusion.p_drop),
                      state_input=str(t.state_input), scheduled_sampling_max=float(t.scheduled_sampling_max),
                      scheduled_sampling_ramp_steps=max(1, int(t.scheduled_sampling_ramp * t.steps)),
                      ema_power=float(t.ema_power), ema_max=float(t.ema_max),
                      prediction_type=diffusion.prediction_type_of(config.diffusion),
                      vision_grad_frames=int(t.vision_grad_frames))


def select_episodes(dataset: Dataset, config) -> list[int]:
    """Episode indices a run uses: the first data.max_episodes, optionally only the labeled ones."""
    n = len(dataset) if not config.data.max_episodes else min(len(dataset), int(config.data.max_episodes))
    mode = str(config.data.episodes)
    if mode == "all":
        return list(range(n))
    if mode != "labeled":
        raise ValueError(f"data.episodes={mode!r}: expected 'all' or 'labeled'")
    sources = {s.strip() for s in str(config.data.label_sources).split(",") if s.strip()}
    out = []
    for i in range(n):
        labels = dataset.read_labels(i)
        if labels is not None and labels.source in sources and bool(np.all(labels.stage >= 0)):
            out.append(i)
    if not out:
        raise ValueError(f"{dataset.root}: data.episodes='labeled' but no episode has complete labels from "
                         f"data.label_sources={sorted(sources)}")
    return out


def split_episodes(num_episodes: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Deterministic train/held-out split of episode indices."""
    if num_episodes < 1:
        raise ValueError("the dataset has no episodes")
    order = np.random.default_rng(seed).permutation(num_episodes)
    n_val = int(round(val_fraction * num_episodes))
    n_val = min(n_val, num_episodes - 1)
    return sorted(order[n_val:].tolist()), sorted(order[:n_val].tolist())


def run_episodes(dataset: Dataset, config) -> tuple[list[int], list[int]]:
    """The dataset indices of a run's training and held-out episodes (`select_episodes`, then `split_episodes`)."""
    candidates = select_episodes(dataset, config)
    train, val = split_episodes(len(candidates), float(config.data.val_fraction), int(config.seed))
    return [candidates[i] for i in train], [candidates[i] for i in val]
