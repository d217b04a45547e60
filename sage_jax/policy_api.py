"""The contract between a trained policy and whatever drives it (evaluation, robot runtime).

`sage_jax.policy.Policy` implements it from a checkpoint; tests may implement it with
scripted fakes. Observations and actions are in the *stored* layout of DESIGN §3
(never normalised, never 6-D rotations): the policy converts internally.

Observation (one control tick)::

    {"rgb": {"camera0": uint8 [H, W, 3]},   # at the dataset resolution (spec.cameras)
     "proprio": float32 [P]}                # TCP xyz (3), axis-angle (3), gripper width (1)

Action: float32 [A]: absolute target TCP xyz (3), axis-angle (3), gripper width (1), base frame.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping, Protocol, Sequence

import numpy as np


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """What a policy expects and produces; stored in every checkpoint's assets."""

    task: str
    fps: float  # control rate the policy was trained at (Hz)
    cameras: Mapping[str, Sequence[int]]  # camera name -> (H, W, 3) at the dataset resolution
    proprio_dim: int
    action_dim: int
    stage_names: Sequence[str]
    n_obs_steps: int
    n_action_steps: int
    horizon: int

    @property
    def num_stages(self) -> int:
        return len(self.stage_names)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["cameras"] = {k: list(v) for k, v in self.cameras.items()}
        d["stage_names"] = list(self.stage_names)
        return d

    @staticmethod
    def from_json(d: Mapping) -> "PolicySpec":
        return PolicySpec(**{**d, "cameras": {k: tuple(v) for k, v in d["cameras"].items()},
                             "stage_names": tuple(d["stage_names"])})

    def describe(self) -> str:
        cams = ", ".join(f"{k} {tuple(v)}" for k, v in self.cameras.items())
        return (f"task={self.task} fps={self.fps:g} cameras=[{cams}] proprio_dim={self.proprio_dim} "
                f"action_dim={self.action_dim} stages={list(self.stage_names)}")


@dataclasses.dataclass(frozen=True)
class PolicyOutput:
    stage_probs: np.ndarray  # float32 [K]: the stage estimate after this observation
    action_chunk: np.ndarray | None  # float32 [n_action_steps, A], first row = action at this observation's time


class PolicyLike(Protocol):
    spec: PolicySpec

    def reset(self, seed: int | None = None) -> None:
        """Forget the observation history and the stage estimate (start of an episode). With ``seed``,
        the episode's sampling randomness depends on it alone, not on the episodes before."""

    def step(self, observation: Mapping, *, sample_chunk: bool, inject_stage: int | None = None) -> PolicyOutput:
        """Advance the stage estimate with this observation; sample an action chunk if asked.

        ``inject_stage`` replaces the policy's stage input by a fixed stage id (the paper's
        causality test): the one-hot of that stage is used as the previous-stage estimate.
        """


# how a seed ensemble (sage_jax.policy_ensemble) makes one chunk from its members'
ENSEMBLE_COMBINE = ("mean_epsilon", "medoid")


def check_ensemble_combine(combine: str, name: str = "ensemble combine") -> str:
    """``combine`` if it names one of ENSEMBLE_COMBINE, else a ValueError that names ``name`` (a flag, say)
    and lists them."""
    if combine not in ENSEMBLE_COMBINE:
        raise ValueError(f"{name}={combine!r}: expected one of {', '.join(ENSEMBLE_COMBINE)}")
    return combine


def check_steps_per_chunk(steps_per_chunk: int | None, spec: PolicySpec) -> int:
    """The re-planning period of `evaluate` and `run_robot`: ``steps_per_chunk`` (None or 0: the spec's
    n_action_steps), checked against the chunk's length; the ValueError names the flag."""
    n = int(spec.n_action_steps)
    value = int(steps_per_chunk or n)
    if not 1 <= value <= n:
        raise ValueError(f"--steps_per_chunk: {steps_per_chunk} out of range [1, n_action_steps={n}] "
                         "(a chunk holds n_action_steps actions)")
    return value


def check_sampling_overrides(guidance_scale=None, inference_steps=None, prefix: str = "",
                             guidance_min_noise=None) -> None:
    """Validate overrides of a checkpoint's sampling settings (None = keep the checkpoint's); the
    ValueError names the setting as ``prefix + name`` (callers with flags pass ``prefix="--"``)."""
    if guidance_scale is not None and not (np.isfinite(guidance_scale) and guidance_scale >= 0):
        raise ValueError(f"{prefix}guidance_scale: {guidance_scale}, expected a finite value >= 0")
    if guidance_min_noise is not None and not 0 <= guidance_min_noise < 1:
        raise ValueError(f"{prefix}guidance_min_noise: {guidance_min_noise}, expected 0 <= value < 1 (guidance runs on "
                         "the denoising steps at timesteps >= value of the chain, its noisy end; 0 = every step)")
    if inference_steps is not None and inference_steps < 1:
        raise ValueError(f"{prefix}inference_steps: {inference_steps}, expected >= 1")
