"""The core's claim on the synthetic ambiguity dataset: SAGE resolves state ambiguity,
the Diffusion Policy baseline (the same model with model.use_state=False) cannot.

At the ambiguous frames (resting at home: same image, same proprioception in every
stage) the expert heads for a different target in each stage. We sample a chunk there
and score it two ways: its error against the expert's chunk, relative to the spread
between the experts' chunks of different stages; and whether it heads for the right
target (the target nearest to the farthest point of the chunk).
"""

import json

import numpy as np
import pytest

from sage_jax.data.synthetic import HOME, _targets
from sage_jax.policy import Policy
from sage_jax.training.offline_eval import episode_predictions

# the tests on the trained_sage/trained_dp session fixtures run in one pytest-xdist worker, so that only one
# worker waits for the models' runs (tests/conftest.py; launch/test.sh runs the suite with --dist loadgroup)
pytestmark = pytest.mark.xdist_group("trained_models")


def heading_target(chunk_xy, num_stages):
    """Index of the target the (raw, stored-layout) chunk heads for: the target nearest to the chunk's
    farthest point from home, or -1 if it stays home."""
    far = chunk_xy[np.argmax(np.linalg.norm(chunk_xy - HOME, axis=1))]
    if np.linalg.norm(far - HOME) < 0.1:
        return -1
    return int(np.argmin(np.linalg.norm(_targets(num_stages) - far, axis=1)))


def held_out_scores(workdir, dataset):
    policy = Policy.load(workdir)
    assert policy.has_stage_estimate == policy.model.spec.use_state  # evaluate reports no accuracy for DP
    held_out = json.loads((workdir / "val_episodes.json").read_text())
    K = dataset.num_stages
    correct = total = 0
    errors, spreads, hits, moving = [], [], 0, 0
    for i in held_out:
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
            raw = policy.transform.action_out(sampled[n], np.asarray(ep.proprio)[t])[:, :2]
            target = heading_target(raw, K)
            moving += target >= 0
            hits += target == stages[t]
    return {"stage_accuracy": correct / total, "chunk_error": float(np.mean(errors)),
            "mode_spread": float(np.mean(spreads)), "heads_for_stage_target": hits / len(errors),
            "moving": moving / len(errors)}


def test_sage_resolves_ambiguity_and_diffusion_policy_cannot(trained_sage, trained_dp, synthetic_dataset):
    sage = held_out_scores(trained_sage, synthetic_dataset)
    dp = held_out_scores(trained_dp, synthetic_dataset)
    print(f"\nSAGE {sage}\nDP   {dp}")
    assert sage["stage_accuracy"] >= 0.99
    # SAGE's chunk follows the current stage's expert ...
    assert sage["heads_for_stage_target"] >= 0.9
    assert sage["chunk_error"] < 0.7 * sage["mode_spread"]  # what remains is the random resting time (measured 0.57)
    # ... the baseline's cannot: it picks a target without knowing the stage, and its error stays
    # near the spread between the modes.
    assert dp["heads_for_stage_target"] <= 0.7
    assert dp["chunk_error"] > 0.8 * dp["mode_spread"] and dp["chunk_error"] > 1.3 * sage["chunk_error"]  # 1.02
