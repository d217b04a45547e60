"""Rebuild (model, params, normaliser, sampling config) from a training workdir.

Used by the core-set feature encoder and the auto-label model: both are ordinary
`sage_jax.training.loop` runs (diffusion-only and state-only), so their checkpoints
are read exactly as the policy reads one.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax

from sage_jax.data.transforms import DataTransform
from sage_jax.inference import SamplingConfig
from sage_jax.models.sage import SAGE, ModelSpec, init_params
from sage_jax.training.builder import model_spec_from_json
from sage_jax.training.checkpoint import Checkpointer, find_checkpoint_dir


@dataclasses.dataclass(frozen=True)
class LoadedModel:
    model: SAGE
    params: object
    transform: DataTransform
    sampling: SamplingConfig
    config: dict
    step: int
    workdir: Path

    @property
    def spec(self) -> ModelSpec:
        return self.model.spec


def load_model(workdir, step: int | None = None) -> LoadedModel:
    """Load the EMA params of a ``python -m sage_jax.train`` workdir (latest step by default)."""
    ckpt = Checkpointer(find_checkpoint_dir(workdir), read_only=True)
    try:
        step = ckpt.latest_step() if step is None else int(step)
        assets = ckpt.restore_assets(step)
        spec = model_spec_from_json(assets["model_spec"])
        model = SAGE(spec)
        config = assets["config"]
        crop = int(config["data"]["crop"])
        cams = assets["policy_spec"]["cameras"]
        shapes = {c: ((crop, crop, 3) if crop else tuple(cams[c][:2]) + (3,)) for c in spec.cameras}
        abstract = jax.eval_shape(lambda r: init_params(model, r, shapes), jax.random.PRNGKey(0))
        params = ckpt.restore_params(step, abstract)
    finally:
        ckpt.close()
    sampling = SamplingConfig(crop=crop, initial_stage=int(config["data"]["initial_stage"]))
    return LoadedModel(model, params, DataTransform.from_json(assets["transform"]), sampling, config, int(step),
                       Path(workdir))


def check_crop(loaded: LoadedModel, dataset) -> None:
    """A centre crop larger than the frames would silently keep a corner strip: refuse it."""
    crop = int(loaded.sampling.crop)
    for c in loaded.spec.cameras:
        h, w = dataset.cameras[c][:2]
        if crop > min(h, w):
            raise ValueError(f"{loaded.workdir}: the model crops {crop} px but {dataset.root} camera {c!r} has "
                             f"{h}x{w} frames; train it with data.crop <= {min(h, w)} "
                             f"(configs/autolabel.py:crop=N)")


def init_from_config(config, dataset, seed: int = 0) -> LoadedModel:
    """A freshly initialised model for ``config`` and ``dataset`` (benchmarks and tests; no training)."""
    from sage_jax.training import builder
    spec = builder.model_spec_from_config(config, dataset)
    model = SAGE(spec)
    crop = int(config.data.crop)
    shapes = {c: ((crop, crop, 3) if crop else tuple(dataset.cameras[c])) for c in spec.cameras}
    params = jax.jit(lambda r: init_params(model, r, shapes))(jax.random.PRNGKey(seed))
    transform = DataTransform.fit(dataset, list(range(len(dataset))), str(config.data.rotation))
    sampling = SamplingConfig(crop=crop, initial_stage=int(config.data.initial_stage))
    return LoadedModel(model, params, transform, sampling, config.to_dict(), 0, Path("."))
