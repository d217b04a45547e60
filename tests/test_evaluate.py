"""sage_jax.evaluate with a fake PolicyLike: tables, timelines, videos, protocols, refusals."""

import json
import subprocess
import sys

import numpy as np
import pytest

from sage_jax.policy_api import PolicySpec
from sage_jax.sim import make_env
from sage_jax.sim.evaluate_lib import SpecMismatch, check_spec, cumulative_success, evaluate
from sage_jax.sim.fake_policy import ExpertPolicy


def test_cumulative_success():
    assert cumulative_success([3, 1, 0, 2], 3) == [0.75, 0.5, 0.25]


def test_evaluate_expert_policy_writes_table_timelines_video(tmp_path):
    env = make_env("push_buttons", image_size=48)
    policy = ExpertPolicy(env, spec=env.spec.as_policy_spec(n_action_steps=1))
    s = evaluate(policy, "push_buttons", trials=2, out=tmp_path, video=True, env=env, log=lambda m: None)
    assert s["cumulative_success"] == [1.0, 1.0, 1.0] and s["protocol"] == "standard"
    assert (tmp_path / "timelines" / "trial_000.png").stat().st_size > 1000
    assert (tmp_path / "videos" / "trial_001.mp4").stat().st_size > 1000
    md = (tmp_path / "results.md").read_text()
    assert "| push_buttons | 1.00 | 1.00 | 1.00 |" in md
    j = json.loads((tmp_path / "results.json").read_text())
    assert j["trials"] == 2 and j["per_trial"][0]["stage_accuracy"] == 1.0
    policy.has_stage_estimate = False  # as Policy reports for a model.use_state=False checkpoint
    s = evaluate(policy, "push_buttons", trials=1, env=env, log=lambda m: None)
    assert s["per_trial"][0]["stage_accuracy"] is None


def test_chunks_are_requested_every_n_action_steps(tmp_path):
    env = make_env("push_buttons", image_size=48)
    policy = ExpertPolicy(env, spec=env.spec.as_policy_spec(n_action_steps=4))
    calls = []
    step = policy.step
    policy.step = lambda obs, *, sample_chunk, inject_stage=None: (calls.append(sample_chunk),
                                                                   step(obs, sample_chunk=sample_chunk))[1]
    s = evaluate(policy, "push_buttons", trials=1, env=env, max_steps=12, log=lambda m: None)
    assert calls == [True, False, False, False] * 3 and s["per_trial"][0]["steps"] == 12
    assert s["steps_per_chunk"] == 4
    # re-planning more often (as run_robot --steps_per_chunk): a chunk every 2 steps, its first 2 rows run
    calls.clear()
    s = evaluate(policy, "push_buttons", trials=1, env=env, max_steps=12, log=lambda m: None, steps_per_chunk=2)
    assert calls == [True, False] * 6 and s["steps_per_chunk"] == 2
    for bad in (5, -1):
        with pytest.raises(ValueError, match=r"--steps_per_chunk: .* \[1, n_action_steps=4\]"):
            evaluate(policy, "push_buttons", trials=1, env=env, max_steps=2, log=lambda m: None, steps_per_chunk=bad)


def test_inject_states_and_endless(tmp_path, monkeypatch):
    from sage_jax.sim.tasks import sort_blocks as sb
    env = make_env("sort_blocks", image_size=48)
    policy = ExpertPolicy(env)
    s = evaluate(policy, "sort_blocks", trials=1, out=tmp_path / "inj", env=env, inject_states="0 1",
                 log=lambda m: None)
    assert s["inject"]["segments"] == 2 and s["inject"]["match_rate"] == 1.0  # the expert alternates red, blue
    assert {i for i in policy.injected} == {0, 1}
    monkeypatch.setattr(sb, "ENDLESS_GOAL", 3)
    env = make_env("sort_blocks:endless", image_size=48)
    logged = []
    s = evaluate(ExpertPolicy(env), "sort_blocks", trials=1, out=tmp_path / "endless", env=env, endless=True,
                 log=logged.append)
    assert s["endless"]["correct_grasps"] == [3]
    assert "trial 1/1: 3 placements, 3 correct grasps" in logged[0], logged  # not "3/4 stages"
    with pytest.raises(ValueError, match="--endless"):
        evaluate(ExpertPolicy(env), "push_buttons", trials=1, endless=True)
    with pytest.raises(ValueError, match="--endless: cannot combine with variant 'distracting'.*endless, clutter"):
        evaluate(ExpertPolicy(env), "sort_blocks:distracting", trials=1, endless=True)
    env = make_env("sort_blocks:clutter", image_size=48)  # the endless protocol, on the clutter scenes
    s = evaluate(ExpertPolicy(env), "sort_blocks:clutter", trials=1, env=env, endless=True, log=lambda m: None)
    assert s["endless"]["correct_grasps"] == [3] and s["task_name"] == "sort_blocks:clutter"
    with pytest.raises(ValueError, match="--inject_states"):
        evaluate(ExpertPolicy(env), "sort_blocks", trials=1, env=env, inject_states="0 7")


def test_spec_mismatch_is_refused_with_both_specs():
    env = make_env("push_buttons", image_size=48)
    good = env.spec.as_policy_spec()
    check_spec(good, env.spec)
    bad = PolicySpec("push_buttons", 10.0, {"camera0": (96, 96, 3)}, 7, 10, good.stage_names, 2, 8, 16)
    with pytest.raises(SpecMismatch) as e:
        check_spec(bad, env.spec)
    msg = str(e.value)
    assert "action_dim 10 != 7" in msg and bad.describe() in msg and env.spec.describe() in msg
    with pytest.raises(SpecMismatch, match="fps"):
        check_spec(PolicySpec("push_buttons", 5.0, {"camera0": (48, 48, 3)}, 7, 7, good.stage_names, 2, 8, 16),
                   env.spec)


def test_unknown_task_lists_valid_names():
    with pytest.raises(ValueError, match="push_buttons:distracting.*wipe_dish"):
        evaluate(None, "push_button", trials=1)
    r = subprocess.run([sys.executable, "-m", "sage_jax.evaluate", "--checkpoint", "/nonexistent",
                        "--task", "sort_blocks:fancy"], capture_output=True, text=True)
    assert r.returncode == 2 and "sort_blocks:endless" in r.stderr and "fancy" in r.stderr


@pytest.mark.slow
@pytest.mark.skipif(not __import__("os").environ.get("SAGE_JAX_SLOW"),
                    reason="trains a tiny SAGE (~2-3 min on 2 shared cores); run with SAGE_JAX_SLOW=1")
def test_trained_tiny_policy_runs_through_evaluate(tmp_path):
    from pathlib import Path

    from sage_jax.sim.collect_lib import collect
    collect("push_buttons", 4, tmp_path / "data", workers=1, image_size=32, log=lambda m: None)
    config = Path(__file__).resolve().parents[1] / "configs" / "tiny.py"
    subprocess.run([sys.executable, "-m", "sage_jax.train", "--config", str(config), "--workdir", str(tmp_path / "run"),
                    f"--config.dataset={tmp_path / 'data'}", "--config.train.steps=4",
                    "--config.train.checkpoint_every=4", "--config.train.log_every=2"], check=True, capture_output=True)
    r = subprocess.run([sys.executable, "-m", "sage_jax.evaluate", "--checkpoint", str(tmp_path / "run"),
                        "--task", "push_buttons", "--trials", "1", "--max_steps", "16", "--out", str(tmp_path / "eval")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads((tmp_path / "eval" / "results.json").read_text())["per_trial"][0]["steps"] == 16
    assert (tmp_path / "eval" / "timelines" / "trial_000.png").exists()
    r = subprocess.run([sys.executable, "-m", "sage_jax.evaluate", "--checkpoint", str(tmp_path / "run"),
                        "--task", "sort_blocks", "--trials", "1"], capture_output=True, text=True)
    assert r.returncode == 2 and "checkpoint:" in r.stderr and "task:" in r.stderr


def test_non_finite_action_ends_trial_as_failure():
    env = make_env("push_buttons", image_size=48)

    class NaNPolicy(ExpertPolicy):
        def step(self, obs, *, sample_chunk, inject_stage=None):
            out = super().step(obs, sample_chunk=sample_chunk)
            return type(out)(out.stage_probs, out.action_chunk * float("nan") if len(self.injected) > 3 else
                             out.action_chunk)

    s = evaluate(NaNPolicy(env), "push_buttons", trials=1, env=env, log=lambda m: None)
    r = s["per_trial"][0]
    assert r["failed"] and "invalid action" in r["failure_reason"] and r["steps"] == 4


def test_trial_trace_reports_where_the_policy_went():
    """sage_jax.sim.trial_trace (launch/trial_trace.py) on the scripted expert: it reaches the first button."""
    from sage_jax.sim.trial_trace import trace

    env = make_env("push_buttons", image_size=32)
    try:
        row = trace(env, ExpertPolicy(env), seed=2)
    finally:
        env.close()
    assert row["stages_completed"] == 3
    assert row["closest_to_first_button_mm"] < 10 and row["lowest_height_m"] < 0.037
    assert sum(row["frames_per_predicted_stage"]) > 50 and min(row["frames_per_predicted_stage"]) > 0
    assert [e[0] for e in row["events"]].count("stage_completed") == 3
    env = make_env("sort_blocks", image_size=32)  # any task: its event log says what was grasped and placed
    try:
        row = trace(env, ExpertPolicy(env), seed=2)
    finally:
        env.close()
    kinds = [e[0] for e in row["events"]]
    assert row["stages_completed"] == 4 and kinds.count("grasp") == 4 and kinds.count("place") == 4
    assert "closest_to_first_button_mm" not in row and row["lowest_height_m"] < 0.05
    # every close of the expert's gripper: centred on a block (within the grasp tolerance), jaws square to it
    closes = row["closes"]
    assert len(closes) == 4 and [c["held"] for c in closes] == [c["block"] for c in closes]
    assert all(np.hypot(*c["offset_mm"][:2]) < 22 and abs(c["yaw_off_deg"]) < 6 for c in closes)
    # and where each grasp was decided: later than the command, on the block it held, still within the rule
    assert all(c["decided"]["block"] == c["held"] and c["decided"]["step"] >= c["step"] for c in closes)
    assert all(np.hypot(*c["decided"]["offset_mm"][:2]) < 22 for c in closes)
    assert all(np.hypot(*c["aimed_mm"][:2]) < 12 for c in closes)  # the expert aims at the centre (+- 7 mm)
    # a grasp event carries the step of the decision that made it (both counted before SimEnv.step's increment)
    grasp_steps = [at for kind, _, at in row["events"] if kind == "grasp"]
    assert grasp_steps == [c["decided"]["step"] for c in closes]


def test_trial_trace_gives_a_grasp_to_the_close_whose_steps_it_happened_in():
    """A grasp made in the very step of the next close command is that close's, not the previous one's."""
    from sage_jax.sim.trial_trace import attribute_closes

    closes = [{"step": 10}, {"step": 20}, {"step": 30}]
    checks = [{"step": 12, "object": "red_0", "offset_mm": [25.0, 0.0, 0.0]},  # the first close: a miss
              {"step": 20, "object": "red_0", "offset_mm": [4.0, 1.0, 0.0]}]  # the second, in its first step
    out = attribute_closes(closes, [(20, "red_0")], checks, steps=40)
    assert [c["held"] for c in out] == [None, "red_0", None]
    assert out[0]["decided"]["step"] == 12 and out[1]["decided"]["step"] == 20 and "decided" not in out[2]
    # the last close owns the steps to the trial's end, not past it
    out = attribute_closes([{"step": 10}], [(39, "blue_1"), (40, "red_1")], [], steps=40)
    assert out[0]["held"] == "blue_1"


def test_evaluate_overrides_guidance_and_denoising_steps(tmp_path):
    """--guidance_scale / --inference_steps / --guidance_min_noise replace the checkpoint's sampling settings,
    --weights_dtype its UNet weights' precision, and the results say so."""
    from pathlib import Path

    fixture = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "push_buttons_scene0"
    r = subprocess.run([sys.executable, "-m", "sage_jax.evaluate", "--checkpoint", str(fixture), "--task",
                        "push_buttons", "--trials", "1", "--max_steps", "8", "--guidance_scale", "0.5",
                        "--inference_steps", "3", "--weights_dtype", "bfloat16", "--guidance_min_noise", "0.4",
                        "--out", str(tmp_path / "eval")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert summary["sampling"]["guidance_scale"] == 0.5 and summary["sampling"]["inference_steps"] == 3
    assert summary["sampling"]["guidance_min_noise"] == 0.4 and summary["weights_dtype"] == "bfloat16"
    assert ("guidance w: 0.5, denoising steps: 3, guided steps: t >= 0.4 of the chain, a chunk every 8 steps, "
            "weights: bfloat16") in (tmp_path / "eval" / "results.md").read_text()
    for flag in ("--guidance_scale=-1", "--guidance_min_noise=1"):
        r = subprocess.run([sys.executable, "-m", "sage_jax.evaluate", "--checkpoint", str(fixture), "--task",
                            "push_buttons", flag], capture_output=True, text=True)
        assert r.returncode != 0 and flag.split("=")[0] + ":" in r.stderr, r.stderr[-500:]


def test_a_trial_replays_alone_as_it_ran_in_an_evaluation():
    """Each trial's diffusion noise is keyed by its scene seed, so trial 2 of an evaluation, run alone (as
    trial_trace replays it), takes the same actions and stage estimates; without a seed, reset() would
    continue the noise stream and the replay would differ."""
    from pathlib import Path

    from sage_jax.policy import Policy
    from sage_jax.sim.evaluate_lib import evaluation_seed, run_trial

    fixture = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "push_buttons_scene0"
    policy = Policy.load(str(fixture), inference_steps=2)
    env = make_env("push_buttons", image_size=int(policy.spec.cameras["camera0"][0]))
    seeds = [evaluation_seed(0, i) for i in range(2)]
    actions = []
    step = env.step
    env.step = lambda a: (actions.append(np.array(a)), step(a))[1]
    try:
        in_sequence = [run_trial(env, policy, s, max_steps=20) for s in seeds][-1]
        ran = np.stack(actions[-len(in_sequence["stage_probs"]):])
        actions.clear()
        alone = run_trial(env, Policy.load(str(fixture), inference_steps=2), seeds[1], max_steps=20)
        np.testing.assert_array_equal(np.stack(actions), ran)
        np.testing.assert_array_equal(alone["stage_probs"], in_sequence["stage_probs"])
        policy.reset()  # no seed: the noise goes on from the last chunk, so the same scene acts otherwise
        obs = env.reset(seed=seeds[1])
        chunk = policy.step(obs, sample_chunk=True).action_chunk
        assert not np.allclose(chunk[0], ran[0])
    finally:
        env.step = step
        env.close()


def test_first_approach_measures_the_heading_of_the_first_chunk():
    """launch/first_approach.py: a policy that replays the demonstration heads 0° off; one that always
    heads along +y is off by the demonstration's heading from +y."""
    import importlib.util
    import types
    from pathlib import Path

    from absl import app, flags  # noqa: F401  (absl.app defines its own flags on import)

    before = set(flags.FLAGS)
    spec = importlib.util.spec_from_file_location(
        "first_approach", Path(__file__).resolve().parent.parent / "launch" / "first_approach.py")
    first_approach = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(first_approach)
    assert set(flags.FLAGS) == before  # importing it defines no flags (absl's are global; the suite loads others)

    T, H = 20, 16
    t = np.arange(T, dtype=np.float32)[:, None]
    action = np.concatenate([-0.01 * t, -0.01 * t, np.zeros((T, 5), np.float32)], 1)  # heading -135°
    episode = types.SimpleNamespace(rgb={"camera0": np.zeros((T, 8, 8, 3), np.uint8)},
                                    proprio=np.zeros((T, 7), np.float32), action=action)

    class Replay:
        spec = types.SimpleNamespace(cameras={"camera0": (8, 8, 3)})
        resets = []

        def __init__(self, chunk):
            self.chunk = chunk

        def reset(self, seed=None):
            self.resets.append(seed)

        def step(self, obs, *, sample_chunk):
            assert sample_chunk and obs["rgb"]["camera0"].shape == (8, 8, 3)
            return types.SimpleNamespace(action_chunk=self.chunk)

    row = first_approach.episode_row(Replay(action[:H]), episode, samples=3)
    assert row["heading_error_deg"] == [0.0, 0.0, 0.0] and row["demo_heading_deg"] == -135.0
    assert Replay.resets == [0, 1, 2]  # each sample its own noise
    north = np.zeros((H, 7), np.float32)
    north[:, 1] = 0.1
    row = first_approach.episode_row(Replay(north), episode, samples=2)
    assert row["heading_error_deg"] == [-135.0, -135.0]  # +90° - (-135°) wraps to -135°
    s = first_approach.summary([row, {"heading_error_deg": [10.0, -10.0]}])
    assert s["share_within_20_deg"] == 0.5 and s["median_abs_heading_error_deg"] == 72.5
