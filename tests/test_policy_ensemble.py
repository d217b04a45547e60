"""EnsemblePolicy: several trainings of one model act as one policy, denoising with their mean ε."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sage_jax.policy import Policy
from sage_jax.policy_ensemble import EnsemblePolicy, load_policy, transform_mismatch

pytestmark = pytest.mark.xdist_group("trained_models")  # as tests/test_policy.py: one worker waits for the models

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "push_buttons_scene0"


def obs(ep, t):
    return {"rgb": {"camera0": np.asarray(ep.rgb["camera0"][t])}, "proprio": np.asarray(ep.proprio[t])}


def run_episode(policy, ep, steps=9):
    policy.reset(seed=3)
    return [policy.step(obs(ep, t), sample_chunk=t % 4 == 0) for t in range(steps)]


def test_one_checkpoint_twice_acts_as_that_checkpoint(trained_sage, synthetic_dataset):
    ep = synthetic_dataset.load_episode(1)
    single = run_episode(Policy.load(trained_sage), ep)
    pair = EnsemblePolicy.load([trained_sage, trained_sage])
    assert pair.members == 2
    for a, b in zip(single, run_episode(pair, ep)):
        np.testing.assert_allclose(b.stage_probs, a.stage_probs, atol=1e-6)
        assert (a.action_chunk is None) == (b.action_chunk is None)
        if a.action_chunk is not None:
            np.testing.assert_allclose(b.action_chunk, a.action_chunk, atol=1e-5)


def test_the_chunk_is_denoised_with_the_members_mean_epsilon(trained_sage, synthetic_dataset):
    """One DDIM step without clipping maps ε linearly to the chunk, so there the ensemble's chunk is the
    members' chunks' mean; and each member keeps its own stage estimate, the ensemble reporting their mean."""
    import dataclasses

    import jax

    from sage_jax.inference import ensemble_policy_step, initial_carry, policy_step

    base = Policy.load(trained_sage)
    other = jax.tree.map(lambda x: x * 1.05 + 0.01, base.params)  # a second "training" of the same model
    cfg = dataclasses.replace(base.sampling, inference_steps=1, clip=False)
    ep = synthetic_dataset.load_episode(2)
    o = {"images": {"camera0": np.asarray(ep.rgb["camera0"][5])[None]},
         "proprio": base.transform.proprio_in(np.asarray(ep.proprio[5], np.float32))[None]}
    rng = jax.random.PRNGKey(7)
    singles = [policy_step(base.model, base.schedule, p, initial_carry(base.model), o, rng, cfg) for p in
               (base.params, other)]
    carries, probs, chunk = ensemble_policy_step(base.model, base.schedule, (base.params, other),
                                                 (initial_carry(base.model),) * 2, o, rng, cfg)
    a, b = np.asarray(singles[0][2]), np.asarray(singles[1][2])
    assert np.abs(a - b).max() > 1e-2  # the members disagree, so the mean is a test
    np.testing.assert_allclose(np.asarray(chunk), (a + b) / 2, atol=1e-5)
    np.testing.assert_allclose(np.asarray(probs), (np.asarray(singles[0][1]) + np.asarray(singles[1][1])) / 2,
                               atol=1e-6)
    for c, s in zip(carries, singles):  # the members' own stage estimates, carried apart
        np.testing.assert_allclose(np.asarray(c["stage_probs"]), np.asarray(s[0]["stage_probs"]), atol=1e-6)


def test_members_that_cannot_be_averaged_are_refused(trained_sage, trained_dp):
    with pytest.raises(ValueError, match=f"(?s)member {trained_dp} differs from {trained_sage} in its "
                                         "architecture.*use_state"):
        EnsemblePolicy.load([trained_sage, trained_dp])
    with pytest.raises(ValueError, match="at least one checkpoint"):
        EnsemblePolicy.load([])
    with pytest.raises(ValueError, match="an empty name"):
        load_policy(f"{trained_sage},")


def test_normalisations_a_little_apart_are_accepted_and_far_apart_refused():
    part = {"low": [0.0, -1.0, 5.0], "high": [1.0, 1.0, 5.0], "identity": [False, True, False], "range_eps": 1e-4}
    a = {"rotation": "rot6d", "action_frame": "absolute", "proprio": part, "action": part}
    near = {**a, "action": {**part, "low": [0.005, -0.5, 5.0]}}  # 0.5 % of dimension 0; dimension 1 is not scaled
    assert transform_mismatch(a, near) is None
    far = {**a, "action": {**part, "high": [1.03, 1.0, 5.0]}}
    assert "action dimension 0: range [0, 1] against [0, 1.03]" in transform_mismatch(a, far)
    assert "action_frame" in transform_mismatch(a, {**a, "action_frame": "relative"})


def test_evaluate_runs_a_comma_separated_ensemble(tmp_path):
    ck = f"{FIXTURE},{FIXTURE}"
    r = subprocess.run([sys.executable, "-m", "sage_jax.evaluate", "--checkpoint", ck, "--task", "push_buttons",
                        "--trials", "1", "--max_steps", "8", "--out", str(tmp_path / "eval")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert summary["ensemble"]["members"] == [str(FIXTURE)] * 2 and summary["checkpoint"] == ck
    assert summary["per_trial"][0]["steps"] == 8
    r = subprocess.run([sys.executable, "-m", "sage_jax.evaluate", "--checkpoint", ck, "--task", "push_buttons"],
                       capture_output=True, text=True)
    assert r.returncode != 0 and "--out" in r.stderr


def test_the_medoid_vote_takes_a_chunk_of_the_majority_per_row():
    import jax.numpy as jnp

    from sage_jax.inference import medoid_chunk

    # row 0: members 1 and 2 agree (toward +1), member 0 heads elsewhere; row 1: members 0 and 2 agree
    a = np.zeros((3, 2, 4, 7), np.float32)
    a[0, 0], a[1, 0], a[2, 0] = -1.0, 1.0, 1.1
    a[0, 1], a[1, 1], a[2, 1] = 0.5, -2.0, 0.45
    out = np.asarray(medoid_chunk(jnp.asarray(a)))
    np.testing.assert_array_equal(out[0], a[1, 0])  # 1.0 lies nearest the other two, not a blend (0.37)
    np.testing.assert_array_equal(out[1], a[2, 1])  # of the two that agree, the one nearer the third
    with pytest.raises(ValueError, match="combine='vote'"):
        EnsemblePolicy.load([FIXTURE, FIXTURE], combine="vote")
