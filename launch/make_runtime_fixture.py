"""Train the small push_buttons policy the runtime tests drive end to end (tests/fixtures/push_buttons_scene0).

    python launch/make_runtime_fixture.py [--out tests/fixtures/push_buttons_scene0] [--steps 1500]

The runtime's must-show is that a *trained* checkpoint completes push_buttons through the unmodified
ur_rtde client (emulated controller) and through the sim backend. Training one that generalises over
random scenes takes ~45 minutes here (configs/sim_cpu.py), too long for a test set-up, so this script
trains a small SAGE on demonstrations of one fixed scene (--task's layout, scene seed 0; the scripted expert's speed,
offsets, pauses and noise still vary per episode) and keeps it, with its training config and the
closed-loop check below, in the fixture directory (fixture.json names the task and scene). The tests then
run ``run_robot`` on that scene. The committed fixture was made on ``push_buttons:scattered`` (the layout
push_buttons had before the button panel became its default).
Only the inference items are kept (EMA params and assets); the optimizer state is dropped.

Steps: collect --episodes expert demonstrations of scene 0 (64 px) -> train -> evaluate --check_trials
closed-loop trials on scene 0 with sage_jax.sim's evaluate loop -> write fixture.json.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

from absl import app, flags

FLAGS = flags.FLAGS
flags.DEFINE_string("out", "tests/fixtures/push_buttons_scene0", "Fixture directory (a checkpoint workdir).")
flags.DEFINE_string("work", "/tmp/sage_jax_runtime_fixture", "Scratch directory (dataset, full workdir).")
flags.DEFINE_integer("episodes", 12, "Expert demonstrations of the fixed scene.")
flags.DEFINE_string("task", "push_buttons:scattered",
                    "push_buttons layout of the scene (the committed fixture: :scattered, the layout it was made on).")
flags.DEFINE_integer("scene_seed", 0, "The scene (button layout, lighting) every demonstration and test uses.")
flags.DEFINE_integer("steps", 3000, "Training steps.")
flags.DEFINE_integer("check_trials", 3, "Closed-loop trials on the scene before the fixture is written.")
flags.DEFINE_enum("action_frame", "absolute", ["absolute", "relative"], "data.action_frame of the fixture policy.")

ROOT = Path(__file__).resolve().parent.parent


def fixture_config(dataset: str, steps: int, action_frame: str = "absolute"):
    sys.path.insert(0, str(ROOT))
    from configs.sim_cpu import get_config

    c = get_config()
    c.dataset = dataset
    c.data.val_fraction = 0.0
    c.model.vision.widths = (16, 32, 64)
    c.model.vision.blocks = (1, 1, 1)
    c.model.vision.num_keypoints = 16
    c.model.vision.feature_dim = 32
    c.model.state.hidden_dim = 64
    c.model.unet.down_dims = (32, 64, 128)
    c.model.unet.step_embed_dim = 32
    c.diffusion.prediction_type = "sample"
    c.data.action_frame = action_frame
    c.train.batch_size = 32
    c.train.steps = steps
    c.train.lr = 1e-3
    c.train.warmup_steps = 100
    c.train.checkpoint_every = 500
    c.train.eval_episodes = 0
    c.train.tensorboard = False
    return c


def collect_scene(out: Path, task: str, episodes: int, scene_seed: int) -> None:
    from sage_jax.data.dataset import Dataset, Labels
    from sage_jax.sim import make_env, make_expert
    from sage_jax.sim.collect_lib import episode_seed
    from sage_jax.sim.registry import parse_task
    from sage_jax.sim.rollout import expert_episode

    name, _ = parse_task(task)
    if name != "push_buttons":
        raise ValueError(f"flag --task: {task!r}, expected push_buttons or one of its variants (the runtime "
                         f"tests press buttons)")
    env = make_env(task, image_size=64)
    if (out / "manifest.json").exists():
        ds = Dataset.open(out)
    else:
        spec = env.spec
        ds = Dataset.create(out, task=name, fps=spec.fps, stage_names=spec.stage_names,
                            cameras={k: v[:2] for k, v in spec.cameras.items()}, proprio_dim=spec.proprio_dim,
                            action_dim=spec.action_dim, metadata={"source": "sim", "scene_seed": scene_seed,
                                                                  "sim_task": task, "image_size": 64, "collector": __file__})
    i, attempt = len(ds), 0
    while len(ds) < episodes:
        s = episode_seed(1000 + scene_seed, i, attempt)
        ep = expert_episode(env, make_expert(env, seed=s), s, scene_seed=scene_seed)
        if not ep["info"]["success"]:
            attempt += 1
            continue
        ds.append_episode(rgb=ep["rgb"], proprio=ep["proprio"], action=ep["action"],
                          labels=Labels.from_stages(ep["stage"], "sim"), info=ep["info"])
        i, attempt = i + 1, 0
        print(f"collect scene {scene_seed}: {len(ds)}/{episodes} episodes", flush=True)
    env.close()


def check(workdir: str, task: str, scene_seed: int, trials: int) -> list:
    from sage_jax.policy import Policy
    from sage_jax.sim import make_env
    from sage_jax.sim.evaluate_lib import run_trial

    policy = Policy.load(workdir)
    env = make_env(task, image_size=64)
    out = []
    for t in range(trials):
        r = run_trial(env, policy, scene_seed, env.task.max_steps)
        out.append({"trial": t, "success": r["success"], "stages_completed": r["stages_completed"],
                    "steps": r["steps"], "failure_reason": r["failure_reason"]})
        print(f"check trial {t}: {out[-1]}", flush=True)
    env.close()
    return out


def main(argv):
    del argv
    from sage_jax.training.loop import train_and_evaluate

    work = Path(FLAGS.work)
    layout = FLAGS.task.replace(":", "_")
    data, run = work / f"data_{layout}", work / f"run_{layout}_{FLAGS.action_frame}_{FLAGS.steps}"
    t0 = time.time()
    collect_scene(data, FLAGS.task, FLAGS.episodes, FLAGS.scene_seed)
    c = fixture_config(str(data), FLAGS.steps, FLAGS.action_frame)
    train_and_evaluate(c, str(run))
    minutes = (time.time() - t0) / 60
    trials = check(str(run), FLAGS.task, FLAGS.scene_seed, FLAGS.check_trials)
    ok = sum(t["success"] for t in trials)
    if ok < FLAGS.check_trials:
        print(f"only {ok}/{FLAGS.check_trials} closed-loop trials succeeded; fixture NOT written (train longer: "
              f"--steps)", file=sys.stderr)
        return 1
    out = Path(FLAGS.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    for name in ("config.json",):
        shutil.copy(run / name, out / name)
    last = max(int(d.name) for d in (run / "checkpoints").iterdir() if d.name.isdigit())
    # only what inference loads, of the last step: no train state, no earlier steps
    shutil.copytree(run / "checkpoints" / str(last), out / "checkpoints" / str(last),
                    ignore=shutil.ignore_patterns("train_state"))
    (out / "fixture.json").write_text(json.dumps({
        "made_by": "python launch/make_runtime_fixture.py", "task": FLAGS.task, "scene_seed": FLAGS.scene_seed,
        "episodes": FLAGS.episodes, "steps": FLAGS.steps, "minutes": round(minutes, 1), "check_trials": trials,
        "date": time.strftime("%Y-%m-%d %H:%M:%S")}, indent=1) + "\n")
    print(f"wrote {out} ({ok}/{FLAGS.check_trials} closed-loop successes on scene {FLAGS.scene_seed})")
    return 0


if __name__ == "__main__":
    app.run(main)
