"""`EnsemblePolicy`: K trainings of one model (a seed ensemble) acting as one `Policy`.

    policy = EnsemblePolicy.load(["runs/sort_blocks_s0", "runs/sort_blocks_s1", "runs/sort_blocks_s2"])
    policy.reset()
    out = policy.step({"rgb": {"camera0": frame}, "proprio": proprio}, sample_chunk=True)

Every member keeps its own stage estimate (its own encoder and state transition network: the members'
m_t live in different spaces); one action chunk is denoised from one x_T with, at each step, the mean of
the members' guided ε (`sage_jax.inference.ensemble_policy_step`; or, with ``combine="medoid"``, each
member denoises its own chunk from that x_T and the one closest to the others is taken), and mapped to
the stored layout with the first member's normalisation. ``out.stage_probs`` is the members' mean
estimate. Not in the paper: the training seed alone moves a sort_blocks success rate by up to 18 trials
in 60 here (RESULTS.md), and a mean over trainings is the usual remedy. The members must share
the architecture, the data layout and normalisation and the sampler, or they are refused with both
sides shown. A chunk costs K times one member's.
"""

from __future__ import annotations

from typing import Sequence

from sage_jax.inference import ensemble_policy_step, ensemble_stage_step, initial_carry
from sage_jax.models import precision
from sage_jax.policy import Policy
from sage_jax.policy_api import check_ensemble_combine, check_sampling_overrides

# what the members of an ensemble must share exactly, as (the checkpoint's asset, what it is)
SHARED_ASSETS = (("model_spec", "architecture"), ("policy_spec", "observation/action spec"))
# The normalisation (the checkpoint's "transform") is taken from the first member. Trainings of one dataset
# with other seeds hold out other episodes, so their ranges differ a little: up to this share of a range
# is accepted on every normalised dimension (the identity dimensions, the 6-D rotation's, are not scaled).
RANGE_TOLERANCE = 0.01


def transform_mismatch(a: dict, b: dict) -> str | None:
    """Where two checkpoints' normalisations differ by more than RANGE_TOLERANCE (None: they agree)."""
    for key in ("rotation", "action_frame"):
        if a.get(key) != b.get(key):
            return f"{key}: {a.get(key)!r} against {b.get(key)!r}"
    for part in ("proprio", "action"):
        x, y = a[part], b[part]
        if x["identity"] != y["identity"] or len(x["low"]) != len(y["low"]):
            return f"{part}: the normalised dimensions differ ({x['identity']} against {y['identity']})"
        for i, identity in enumerate(x["identity"]):
            span = max(x["high"][i] - x["low"][i], y["high"][i] - y["low"][i], float(x.get("range_eps", 0.0)))
            off = max(abs(x["low"][i] - y["low"][i]), abs(x["high"][i] - y["high"][i]))
            if not identity and off > RANGE_TOLERANCE * span:
                return (f"{part} dimension {i}: range [{x['low'][i]:.6g}, {x['high'][i]:.6g}] against "
                        f"[{y['low'][i]:.6g}, {y['high'][i]:.6g}] (more than {RANGE_TOLERANCE:.0%} apart)")
    return None


def check_members(names: Sequence[str], assets: Sequence[dict], samplings: Sequence) -> None:
    """Refuse members that cannot be averaged: the ValueError names both checkpoints and shows both sides."""
    first = names[0]
    for name, a, sampling in zip(names[1:], assets[1:], samplings[1:]):
        for key, what in SHARED_ASSETS:
            if a[key] != assets[0][key]:
                raise ValueError(f"ensemble member {name} differs from {first} in its {what} ({key}):\n"
                                 f"  {first}: {assets[0][key]}\n  {name}: {a[key]}")
        mismatch = transform_mismatch(assets[0]["transform"], a["transform"])
        if mismatch:
            raise ValueError(f"ensemble member {name} differs from {first} in its normalisation of proprio and "
                             f"actions (transform), which the members' mean ε needs to share: {mismatch}")
        if sampling != samplings[0]:
            raise ValueError(f"ensemble member {name} differs from {first} in its sampling settings:\n"
                             f"  {first}: {samplings[0]}\n  {name}: {sampling}")
        ours, theirs = assets[0]["config"]["diffusion"], a["config"]["diffusion"]
        for key in ("train_timesteps", "beta_schedule"):
            if ours[key] != theirs[key]:
                raise ValueError(f"ensemble member {name} differs from {first} in diffusion.{key}: "
                                 f"{ours[key]!r} against {theirs[key]!r}")


class EnsemblePolicy(Policy):
    """A `Policy` whose ``params`` is a tuple of K members' parameter trees (and its carry K carries);
    ``combine``: how the members make one chunk (`sage_jax.policy_api.ENSEMBLE_COMBINE`)."""

    def __init__(self, *args, combine: str = "mean_epsilon", member_robot_limits: Sequence[dict] | None = None,
                 **kwargs):
        self.combine = check_ensemble_combine(combine)
        super().__init__(*args, **kwargs)
        # each member's config.robot (its safety limits), which `sage_jax.run_robot` checks agree
        self.member_robot_limits = [dict(r) for r in member_robot_limits or [self.robot_limits] * len(self.params)]

    @classmethod
    def load(cls, checkpoints: Sequence[str], *, step: int | None = None, guidance_scale: float | None = None,
             inference_steps: int | None = None, seed: int = 0, weights_dtype: str = "float32",
             guidance_min_noise: float | None = None, combine: str = "mean_epsilon") -> "EnsemblePolicy":
        """As `Policy.load`, for a list of checkpoint directories (``step``: the same step of each; None: each
        one's latest). One checkpoint gives a one-member ensemble, which acts as `Policy.load` of it.
        ``combine="medoid"`` votes among the members' own chunks instead of averaging their ε."""
        checkpoints = [str(c) for c in checkpoints]
        if not checkpoints:
            raise ValueError("EnsemblePolicy.load: give at least one checkpoint directory")
        check_sampling_overrides(guidance_scale, inference_steps, guidance_min_noise=guidance_min_noise)
        precision.check_weights_dtype(weights_dtype)
        parts = [cls._restore(c, step, guidance_scale, inference_steps, guidance_min_noise) for c in checkpoints]
        check_members(checkpoints, [p["assets"] for p in parts], [p["sampling"] for p in parts])
        first = dict(parts[0])
        first["params"] = tuple(precision.inference_weights(p["params"], weights_dtype) for p in parts)
        first["assets"] = {**first["assets"], "members": checkpoints,
                           "member_steps": [p["checkpoint_step"] for p in parts], "combine": combine}
        return cls(**first, seed=seed, weights_dtype=weights_dtype, combine=combine,
                   member_robot_limits=[p["config"].get("robot", {}) for p in parts])

    @property
    def members(self) -> int:
        return len(self.params)

    @staticmethod
    def _inference_weights(params, weights_dtype: str):
        precision.check_weights_dtype(weights_dtype)
        if not isinstance(params, tuple) or not params:
            raise ValueError("EnsemblePolicy: params must be a non-empty tuple of the members' parameter trees")
        return params  # converted per member by `load`

    def _initial_carry(self):
        return tuple(initial_carry(self.model) for _ in self.params)

    def _step_functions(self):
        model, schedule, cfg = self.model, self.schedule, self.sampling
        return (lambda p, c, o, ov: ensemble_stage_step(model, p, c, o, cfg, ov)[:2],
                lambda p, c, o, r, ov: ensemble_policy_step(model, schedule, p, c, o, r, cfg, ov, self.combine))


def checkpoint_names(checkpoint: str) -> list[str]:
    """The directories of a ``--checkpoint`` value: one, or a comma-separated list of an ensemble's members."""
    names = [c.strip() for c in str(checkpoint).split(",")]
    if any(not c for c in names):
        raise ValueError(f"checkpoint {checkpoint!r}: an empty name in the comma-separated list")
    return names


def load_policy(checkpoint: str, combine: str = "mean_epsilon", **kwargs) -> Policy:
    """`Policy.load` of one checkpoint directory, or `EnsemblePolicy.load` of a comma-separated list of them
    (the ``--checkpoint`` and ``--ensemble_combine`` flags of `sage_jax.evaluate` and `sage_jax.run_robot`)."""
    names = checkpoint_names(checkpoint)
    if len(names) == 1:
        return Policy.load(names[0], **kwargs)
    return EnsemblePolicy.load(names, combine=combine, **kwargs)

