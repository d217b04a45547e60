"""`Policy`: a trained SAGE loaded from a checkpoint alone, with its inference compiled
ahead of time at load (the first real step is not a compile, and shape drift raises
instead of recompiling).

    policy = Policy.load("runs/push_buttons")
    policy.reset()
    out = policy.step({"rgb": {"camera0": frame}, "proprio": proprio}, sample_chunk=True)
    out.stage_probs, out.action_chunk      # [K], [n_action_steps, 7] in the stored layout
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from sage_jax.data.transforms import DataTransform
from sage_jax.inference import SamplingConfig, initial_carry, policy_step, stage_step
from sage_jax.models import diffusion, precision
from sage_jax.models.sage import SAGE, init_params
from sage_jax.policy_api import PolicyOutput, PolicySpec, check_sampling_overrides
from sage_jax.training import builder
from sage_jax.training.checkpoint import Checkpointer, abstract_like, find_checkpoint_dir


class Policy:
    def __init__(self, model: SAGE, params, transform: DataTransform, spec: PolicySpec, sampling: SamplingConfig,
                 schedule: diffusion.Schedule, config: Mapping, *, seed: int = 0, checkpoint_step: int | None = None,
                 weights_dtype: str = "float32", assets: Mapping | None = None):
        params = self._inference_weights(params, weights_dtype)  # checks weights_dtype
        self.weights_dtype = weights_dtype
        self.model, self.params, self.transform, self.spec = model, params, transform, spec
        self.sampling, self.schedule, self.config = sampling, schedule, dict(config)
        self.checkpoint_step = checkpoint_step
        self.assets = dict(assets or {})  # the checkpoint's stored JSON assets (empty when built from parts)
        self._seed_key = jax.random.PRNGKey(seed)
        self._rng = self._seed_key
        self._calls = 0
        self._compile()
        self.reset()

    @property
    def has_stage_estimate(self) -> bool:
        """False for the Diffusion Policy baseline (``model.use_state=False``), whose stage_probs are uniform."""
        return bool(self.model.spec.use_state)

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, checkpoint, *, step: int | None = None, guidance_scale: float | None = None,
             inference_steps: int | None = None, seed: int = 0, weights_dtype: str = "float32",
             guidance_min_noise: float | None = None) -> "Policy":
        """``guidance_scale``, ``inference_steps``, ``guidance_min_noise``: overrides of the checkpoint's
        sampling settings (None: the checkpoint's). ``weights_dtype="bfloat16"`` stores the noise predictor's
        conv kernels in bfloat16, ``"int8"`` its large ones in int8 and the rest in bfloat16 (faster chunks on
        CPU, see `sage_jax.models.precision`); the default keeps the checkpoint's float32 weights."""
        check_sampling_overrides(guidance_scale, inference_steps, guidance_min_noise=guidance_min_noise)
        precision.check_weights_dtype(weights_dtype)
        parts = cls._restore(checkpoint, step, guidance_scale, inference_steps, guidance_min_noise)
        return cls(**parts, seed=seed, weights_dtype=weights_dtype)

    @staticmethod
    def _restore(checkpoint, step, guidance_scale, inference_steps, guidance_min_noise) -> dict:
        """The constructor's arguments from one checkpoint, "assets" added (its stored JSON assets)."""
        ckpt = Checkpointer(find_checkpoint_dir(checkpoint), read_only=True)
        step = ckpt.latest_step() if step is None else step
        assets = ckpt.restore_assets(step)
        model_spec = builder.model_spec_from_json(assets["model_spec"])
        model = SAGE(model_spec)
        config = assets["config"]
        crop = int(config["data"]["crop"])
        spec = PolicySpec.from_json(assets["policy_spec"])
        shapes = {c: ((crop, crop, 3) if crop else tuple(spec.cameras[c])) for c in model_spec.cameras}
        abstract = jax.eval_shape(lambda r: init_params(model, r, shapes), jax.random.PRNGKey(0))
        params = ckpt.restore_params(step, abstract)
        ckpt.close()
        d = config["diffusion"]
        sampling = SamplingConfig(
            crop=crop,
            guidance_scale=float(d["guidance_scale"] if guidance_scale is None else guidance_scale),
            guidance_min_noise=float(d.get("guidance_min_noise", 0.0) if guidance_min_noise is None
                                     else guidance_min_noise),
            inference_steps=int(d["inference_steps"] if inference_steps is None else inference_steps),
            sampler=str(d["sampler"]), clip=bool(d["clip_sample"]),
            initial_stage=int(config["data"].get("initial_stage", 0)),
            prediction_type=diffusion.prediction_type_of(d))
        schedule = diffusion.make_schedule(int(d["train_timesteps"]), str(d["beta_schedule"]))
        return dict(model=model, params=params, transform=DataTransform.from_json(assets["transform"]), spec=spec,
                    sampling=sampling, schedule=schedule, config=config, checkpoint_step=step, assets=assets)

    @property
    def robot_limits(self) -> dict:
        """Safety limits stored with the checkpoint (config.robot)."""
        return dict(self.config.get("robot", {}))

    # ------------------------------------------------------------------ compile
    @staticmethod
    def _inference_weights(params, weights_dtype: str):
        return precision.inference_weights(params, weights_dtype)

    def _initial_carry(self):
        return initial_carry(self.model)

    def _step_functions(self):
        """(stage_fn(params, carry, obs, override) -> (carry, probs),
        policy_fn(params, carry, obs, rng, override) -> (carry, probs, chunk)), to be jitted."""
        model, schedule, cfg = self.model, self.schedule, self.sampling
        return (lambda p, c, o, ov: stage_step(model, p, c, o, cfg, ov)[:2],
                lambda p, c, o, r, ov: policy_step(model, schedule, p, c, o, r, cfg, ov))

    def _example_inputs(self):
        s = self.model.spec
        obs = {"images": {c: jax.ShapeDtypeStruct((1,) + tuple(self.spec.cameras[c]), jnp.uint8) for c in s.cameras},
               "proprio": jax.ShapeDtypeStruct((1, s.proprio_dim), jnp.float32)}
        carry = jax.eval_shape(self._initial_carry)
        override = jax.ShapeDtypeStruct((1, s.num_stages), jnp.float32)
        return carry, obs, override

    def _compile(self):
        stage_fn, policy_fn = self._step_functions()
        carry, obs, override = self._example_inputs()
        params = abstract_like(self.params)
        rng = jax.eval_shape(lambda: jax.random.PRNGKey(0))
        t0 = time.perf_counter()
        self._stage_step = jax.jit(stage_fn).lower(params, carry, obs, override).compile()
        self._policy_step = jax.jit(policy_fn).lower(params, carry, obs, rng, override).compile()
        self.compile_seconds = time.perf_counter() - t0

    # ------------------------------------------------------------------ acting
    def reset(self, seed: int | None = None) -> None:
        """Start an episode: the stage estimate from its initial carry.

        With ``seed``, the diffusion noise of the episode's chunks is keyed by (the policy's seed, ``seed``)
        alone, so the episode replays the same whatever ran before it (`sim.evaluate_lib.run_trial` passes the
        trial's scene seed). Without, the noise stream continues from the last episode.
        """
        self._carry = self._initial_carry()
        if seed is not None:
            self._rng = jax.random.fold_in(self._seed_key, int(seed) & 0xFFFFFFFF)
            self._calls = 0

    def _observation(self, observation: Mapping):
        if "rgb" not in observation or "proprio" not in observation:
            raise ValueError(f"observation must have keys 'rgb' and 'proprio'; got {sorted(observation)}")
        images = {}
        for cam, shape in self.spec.cameras.items():
            if cam not in observation["rgb"]:
                raise ValueError(f"observation['rgb'] lacks camera {cam!r}; the policy expects {dict(self.spec.cameras)}")
            frame = np.asarray(observation["rgb"][cam])
            if frame.shape != tuple(shape) or frame.dtype != np.uint8:
                raise ValueError(f"observation['rgb'][{cam!r}] is {frame.dtype}{list(frame.shape)}, expected "
                                 f"uint8{list(shape)} (the dataset resolution)")
            images[cam] = frame[None]
        proprio = np.asarray(observation["proprio"], np.float32)
        if proprio.shape != (self.spec.proprio_dim,):
            raise ValueError(f"observation['proprio'] has shape {proprio.shape}, expected ({self.spec.proprio_dim},)")
        if not np.all(np.isfinite(proprio)):
            raise ValueError("observation['proprio'] holds NaN or Inf")
        return {"images": images, "proprio": self.transform.proprio_in(proprio)[None]}

    def _override(self, inject_stage):
        k = self.spec.num_stages
        if inject_stage is None:
            return np.zeros((1, k), np.float32)
        if not 0 <= int(inject_stage) < k:
            raise ValueError(f"inject_stage={inject_stage}: expected a stage id in [0, {k})")
        return np.eye(k, dtype=np.float32)[[int(inject_stage)]]

    def step(self, observation: Mapping, *, sample_chunk: bool, inject_stage: int | None = None) -> PolicyOutput:
        obs = self._observation(observation)
        override = self._override(inject_stage)
        if not sample_chunk:
            self._carry, probs = self._stage_step(self.params, self._carry, obs, override)
            return PolicyOutput(np.asarray(probs[0]), None)
        self._calls += 1
        rng = jax.random.fold_in(self._rng, self._calls)
        self._carry, probs, chunk = self._policy_step(self.params, self._carry, obs, rng, override)
        s = self.spec
        start = s.n_obs_steps - 1
        # relative-frame chunks are in the frame of the TCP pose observed now (sage_jax.data.action_frame)
        actions = self.transform.action_out(np.asarray(chunk[0, start:start + s.n_action_steps]),
                                            np.asarray(observation["proprio"], np.float32))
        return PolicyOutput(np.asarray(probs[0]), actions)
