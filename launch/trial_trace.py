"""Where a policy went: replay closed-loop trials and report, per trial, how many frames the policy spent
in each predicted stage, the task's events (grasps, drops, placements, presses, with their steps), the
lowest and the final TCP position, on push_buttons the closest approach to the first button
(distance in the table plane, and the TCP height there), and on sort_blocks every close of the gripper
(the nearest block's offset from the jaws when the close was commanded and again when the grasp was
decided, the yaw between them, and whether it held). A diagnosis for a checkpoint whose success table
says only "0/3 stages".

    python launch/trial_trace.py --checkpoint runs/pb_sage --seeds 0:6 [--task sort_blocks] [--step N] \
        [--guidance_scale W] [--guidance_min_noise 0.15] --out trace.json

--seeds are scene seeds, START:STOP or a comma-separated list; `sage_jax.evaluate`'s trial i uses scene
seed evaluation_seed(--seed, i) (listed per trial in its results.json). A trial's sampling noise is keyed
by its scene seed, so with the same checkpoint, step and guidance a traced trial is the evaluated one
(evaluations made before this keying, 2026-12-14 and earlier, drew their noise in sequence and do not replay).
"""

from __future__ import annotations

import json

from absl import app, flags

from sage_jax.policy_api import ENSEMBLE_COMBINE

FLAGS = flags.FLAGS
flags.DEFINE_string("checkpoint", None, "Checkpoint directory, or a comma-separated list of them (a seed "
                    "ensemble, as sage_jax.evaluate's flag).", required=True)
flags.DEFINE_enum("ensemble_combine", "mean_epsilon", list(ENSEMBLE_COMBINE),
                  "With several --checkpoint: how the members make a chunk, as sage_jax.evaluate's flag.")
flags.DEFINE_integer("step", None, "Checkpoint step (default: the latest).")
flags.DEFINE_string("task", "push_buttons", "task[:variant], e.g. push_buttons or sort_blocks:distracting.")
flags.DEFINE_string("seeds", "0:6", "Trial scene seeds: START:STOP, or a comma-separated list.")
flags.DEFINE_string("out", "trial_trace.json", "Output JSON.")
flags.DEFINE_float("guidance_scale", None, "Classifier-free guidance w (default: the checkpoint's).")
flags.DEFINE_float("guidance_min_noise", None, "Guide only the denoising steps at timesteps >= this share of the "
                   "chain, as sage_jax.evaluate's flag (default: the checkpoint's).")
flags.DEFINE_integer("steps_per_chunk", 0, "Sample a chunk every this many steps, as sage_jax.evaluate's flag "
                     "(0: the checkpoint's n_action_steps).")


def main(argv):
    del argv
    from sage_jax.policy_ensemble import load_policy
    from sage_jax.sim import make_env
    from sage_jax.sim.trial_trace import trace

    try:
        if ":" in FLAGS.seeds:
            start, stop = (int(x) for x in FLAGS.seeds.split(":"))
            seeds = list(range(start, stop))
        else:
            seeds = [int(x) for x in FLAGS.seeds.split(",")]
    except ValueError:
        raise app.UsageError(f"--seeds={FLAGS.seeds!r}: expected START:STOP or a comma-separated list of integers")
    policy = load_policy(FLAGS.checkpoint, combine=FLAGS.ensemble_combine, step=FLAGS.step,
                         guidance_scale=FLAGS.guidance_scale, guidance_min_noise=FLAGS.guidance_min_noise)
    env = make_env(FLAGS.task, image_size=int(next(iter(policy.spec.cameras.values()))[0]))
    rows = []
    try:
        for seed in seeds:
            rows.append(trace(env, policy, seed, steps_per_chunk=FLAGS.steps_per_chunk))
            print(json.dumps(rows[-1]), flush=True)
    finally:
        env.close()
    with open(FLAGS.out, "w") as f:
        json.dump({"checkpoint": FLAGS.checkpoint, "step": policy.checkpoint_step, "task": FLAGS.task,
                   "guidance_scale": policy.sampling.guidance_scale,
                   "guidance_min_noise": policy.sampling.guidance_min_noise, "steps_per_chunk": FLAGS.steps_per_chunk,
                   "trials": rows}, f, indent=1)
    print(f"wrote {FLAGS.out}")


if __name__ == "__main__":
    app.run(main)
