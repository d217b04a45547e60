"""The core's claim on the synthetic ambiguity dataset: SAGE resolves state ambiguity,
the Diffusion Policy baseline (the same model with model.use_state=False) cannot."""

import json

import numpy as np
import pytest

from sage_jax.policy import Policy
from sage_jax.training.offline_eval import episode_predictions


def held_out_scores(workdir, dataset):
    policy = Policy.load(workdir)
    assets_val = json.loads((workdir / "val_episodes.json").read_text())
    correct = total = 0
    errors, spreads = [], []
    for i in assets_val:
        ep = dataset.load_episode(i)
        stages = dataset.read_labels(i).stage
        ambiguous = np.flatnonzero(np.asarray(ep.info["ambiguous"]))
        out = episode_predictions(policy.model, policy.schedule, policy.params, ep, policy.transform,
                                  policy.sampling, ambiguous)
        correct += int(np.sum(out["stage_probs"].argmax(-1) == stages))
        total += ep.length
        expert, sampled = out["expert_chunks"], out["sampled_chunks"]
        for n, t in enumerate(ambiguous):
            others = [expert[k] for k, u in enumerate(ambiguous) if stages[u] != stages[t]]
            spreads.append(np.mean([np.abs(expert[n] - o)[..., :2].mean() for o in others]))
            errors.append(np.abs(sampled[n] - expert[n])[..., :2].mean())
    return correct / total, float(np.mean(errors)), float(np.mean(spreads))


def test_sage_resolves_ambiguity_and_diffusion_policy_cannot(trained_sage, trained_dp, synthetic_dataset):
    accuracy, sage_error, spread = held_out_scores(trained_sage, synthetic_dataset)
    _, dp_error, _ = held_out_scores(trained_dp, synthetic_dataset)
    print(f"SAGE stage accuracy {accuracy:.4f}; chunk error at ambiguous frames: SAGE {sage_error:.3f}, "
          f"DP {dp_error:.3f}, spread between modes {spread:.3f}")
    assert accuracy >= 0.99
    assert sage_error < 0.3 * spread  # SAGE's chunk follows the current stage's expert
    assert dp_error > 0.5 * spread  # DP's stays near the spread between the modes
