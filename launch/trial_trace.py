"""Where a push_buttons policy went: replay closed-loop trials and report, per trial, the closest approach
to the first button (distance in the table plane, and the TCP height there), the lowest TCP height, the
final TCP position and how many frames the policy spent in each predicted stage. A diagnosis for a
checkpoint whose success table says only "0/3 stages".

    python launch/trial_trace.py --checkpoint runs/pb_sage --seeds 0:6 [--step N] --out trace.json
"""

from __future__ import annotations

import json

import numpy as np
from absl import app, flags

FLAGS = flags.FLAGS
flags.DEFINE_string("checkpoint", None, "Checkpoint directory.", required=True)
flags.DEFINE_integer("step", None, "Checkpoint step (default: the latest).")
flags.DEFINE_string("task", "push_buttons", "push_buttons or push_buttons:distracting.")
flags.DEFINE_string("seeds", "0:6", "Trial scene seeds, START:STOP.")
flags.DEFINE_string("out", "trial_trace.json", "Output JSON.")


def trace(env, policy, seed: int) -> dict:
    from sage_jax.sim.evaluate_lib import run_trial
    from sage_jax.sim.tasks import push_buttons as pb

    tcps = []
    step = env.step

    def logged(action):
        res = step(action)
        tcps.append(env.tcp_pose()[:3].copy())
        return res

    env.step = logged
    try:
        r = run_trial(env, policy, seed, env.task.max_steps)
    finally:
        env.step = step
    tcps = np.asarray(tcps).reshape(-1, 3)
    first = env.task.positions[pb.ORDER[0]]
    d = np.hypot(*(tcps[:, :2] - first[:2]).T) if len(tcps) else np.zeros(0)
    i = int(np.argmin(d)) if len(d) else 0
    return {"seed": seed, "stages_completed": r["stages_completed"], "failure_reason": r["failure_reason"],
            "closest_to_first_button_mm": float(d[i] * 1000) if len(d) else None,
            "height_there_m": float(tcps[i, 2]) if len(d) else None, "closest_at_step": i,
            "lowest_height_m": float(tcps[:, 2].min()) if len(d) else None,
            "final_tcp": tcps[-1].round(4).tolist() if len(d) else None,
            "frames_per_predicted_stage": np.bincount(r["stage_probs"].argmax(-1),
                                                      minlength=policy.spec.num_stages).tolist()}


def main(argv):
    del argv
    from sage_jax.policy import Policy
    from sage_jax.sim import make_env

    start, stop = (int(x) for x in FLAGS.seeds.split(":"))
    policy = Policy.load(FLAGS.checkpoint, step=FLAGS.step)
    env = make_env(FLAGS.task, image_size=int(next(iter(policy.spec.cameras.values()))[0]))
    rows = []
    try:
        for seed in range(start, stop):
            rows.append(trace(env, policy, seed))
            print(json.dumps(rows[-1]), flush=True)
    finally:
        env.close()
    with open(FLAGS.out, "w") as f:
        json.dump({"checkpoint": FLAGS.checkpoint, "step": policy.checkpoint_step, "task": FLAGS.task,
                   "trials": rows}, f, indent=1)
    print(f"wrote {FLAGS.out}")


if __name__ == "__main__":
    app.run(main)
