"""Evaluate a checkpoint in closed loop on a simulated task (the paper's protocol).

    python -m sage_jax.evaluate --checkpoint runs/push_buttons/ckpt --task push_buttons:distracting --trials 20
    python -m sage_jax.evaluate --checkpoint runs/sort_blocks/ckpt --task sort_blocks --endless --trials 3
    python -m sage_jax.evaluate --checkpoint runs/sort_blocks/ckpt --task sort_blocks --inject_states "0 0 1 1 0 1"
    python -m sage_jax.evaluate --checkpoint runs/s0,runs/s1,runs/s2 --task sort_blocks --out eval/ensemble

Writes results.md / results.json (per-stage cumulative success), timelines/trial_NNN.png
and, with --video, videos/trial_NNN.mp4 under --out (default: CHECKPOINT/eval/TASK).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from absl import app, flags

from sage_jax.models.precision import WEIGHTS_DTYPES
from sage_jax.policy_api import ENSEMBLE_COMBINE
from sage_jax.sim.registry import list_tasks

_CHECKPOINT = flags.DEFINE_string("checkpoint", None, "checkpoint directory (sage_jax.policy.Policy.load), or a "
                                  "comma-separated list of trainings of one model to act as a seed ensemble "
                                  "(sage_jax.policy_ensemble; needs --out)")
_TASK = flags.DEFINE_string("task", None, f"task[:variant], one of: {', '.join(list_tasks())}")
_TRIALS = flags.DEFINE_integer("trials", 20, "closed-loop trials (the paper uses 20)")
_OUT = flags.DEFINE_string("out", None, "output directory (default: CHECKPOINT/eval/TASK)")
_VIDEO = flags.DEFINE_bool("video", False, "write one MP4 per trial")
_ENDLESS = flags.DEFINE_bool("endless", False, "endless protocol (sort_blocks): consecutive correct grasps, up to 50")
_INJECT = flags.DEFINE_string("inject_states", None,
                              'causality test: stage ids, one per segment/grasp, e.g. "0 0 1 1 0 1" (sort_blocks: 0 red, 1 blue)')
_MAX_STEPS = flags.DEFINE_integer("max_steps", None, "step limit per trial (default: the task's)")
_SEED = flags.DEFINE_integer("seed", 0, "base seed of the trial scenes")
_STEP = flags.DEFINE_integer("step", None, "checkpoint step to evaluate (default: the latest)")
_GUIDANCE = flags.DEFINE_float("guidance_scale", None, "classifier-free guidance w (default: the checkpoint's; "
                               "0 = the state-conditioned branch alone)")
_GUIDANCE_MIN_NOISE = flags.DEFINE_float("guidance_min_noise", None, "guide only the denoising steps at timesteps >= "
                                         "this share of the chain (0 = every step, the paper's; default: the "
                                         "checkpoint's)")
_INFER_STEPS = flags.DEFINE_integer("inference_steps", None, "denoising steps per chunk (default: the checkpoint's)")
_STEPS_PER_CHUNK = flags.DEFINE_integer("steps_per_chunk", 0, "sample a chunk every this many steps "
                                        "(1..n_action_steps; 0 = the checkpoint's n_action_steps)")
_COMBINE = flags.DEFINE_enum("ensemble_combine", "mean_epsilon", list(ENSEMBLE_COMBINE),
                             "with several --checkpoint: denoise one chunk with the members' mean ε, or let each "
                             "member denoise its own and take the one closest to the others (medoid)")
_WEIGHTS_DTYPE = flags.DEFINE_enum("weights_dtype", "float32", list(WEIGHTS_DTYPES),
                                   "noise predictor conv weights at inference (bfloat16, int8: faster chunks on CPU; "
                                   "sage_jax.models.precision)")


def main(argv) -> None:
    del argv
    from sage_jax.sim.evaluate_lib import evaluate
    from sage_jax.sim.registry import parse_task

    if not _CHECKPOINT.value:
        raise app.UsageError("flag --checkpoint: give a checkpoint directory")
    if not _TASK.value:
        raise app.UsageError(f"flag --task: give one of {', '.join(list_tasks())}")
    try:
        parse_task(_TASK.value)
    except ValueError as e:
        print(f"error: flag --task: {e}", file=sys.stderr)
        sys.exit(2)
    ensemble = "," in _CHECKPOINT.value
    if ensemble and not _OUT.value:
        raise app.UsageError("flag --out: give an output directory for an ensemble of checkpoints (--checkpoint A,B,...)")
    try:
        from sage_jax.policy_ensemble import load_policy
    except ImportError as e:
        print(f"error: sage_jax.policy is not available ({e})", file=sys.stderr)
        sys.exit(2)
    from sage_jax.policy_api import check_sampling_overrides
    try:
        check_sampling_overrides(_GUIDANCE.value, _INFER_STEPS.value, prefix="--",
                                 guidance_min_noise=_GUIDANCE_MIN_NOISE.value)
    except ValueError as e:
        raise app.UsageError(f"flag {e}") from e
    try:
        policy = load_policy(_CHECKPOINT.value, combine=_COMBINE.value, step=_STEP.value, guidance_scale=_GUIDANCE.value,
                             inference_steps=_INFER_STEPS.value, weights_dtype=_WEIGHTS_DTYPE.value,
                             guidance_min_noise=_GUIDANCE_MIN_NOISE.value)
    except ValueError as e:
        print(f"error: flag --checkpoint: {e}", file=sys.stderr)
        sys.exit(2)
    out = _OUT.value or str(Path(_CHECKPOINT.value) / "eval" / (_TASK.value.replace(":", "_")
                                                               + ("_endless" if _ENDLESS.value else "")
                                                               + ("_inject" if _INJECT.value else "")))
    try:
        summary = evaluate(policy, _TASK.value, _TRIALS.value, out, video=_VIDEO.value, endless=_ENDLESS.value,
                           inject_states=_INJECT.value, max_steps=_MAX_STEPS.value, seed=_SEED.value,
                           checkpoint=_CHECKPOINT.value, steps_per_chunk=_STEPS_PER_CHUNK.value)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    print((Path(out) / "results.md").read_text())
    print(json.dumps({"cumulative_success": summary["cumulative_success"],
                      "seconds_per_trial": summary["seconds_per_trial"], "out": out}))


if __name__ == "__main__":
    app.run(main)
