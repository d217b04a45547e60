"""Where a policy went in a closed-loop trial (launch/trial_trace.py prints these per trial).

For every task: the frames spent in each predicted stage, the task's event log (grasps, drops,
placements, presses, stage completions, with the step of each), the lowest TCP height and the final
TCP position. For push_buttons also the closest approach to the first button (in the table plane, with
the TCP height there)."""

from __future__ import annotations

import numpy as np


def trace(env, policy, seed: int) -> dict:
    """One trial of ``policy`` on scene ``seed`` of ``env``, traced."""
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
    row = {"seed": seed, "stages_completed": r["stages_completed"], "failure_reason": r["failure_reason"],
           "frames_per_predicted_stage": np.bincount(r["stage_probs"].argmax(-1),
                                                     minlength=policy.spec.num_stages).tolist(),
           "events": [[str(kind), str(what), int(at)] for kind, what, at in env.task.events]}
    if not tcps:  # the policy's first action was refused: the arm never moved
        return row
    tcps = np.asarray(tcps)
    row.update(lowest_height_m=float(tcps[:, 2].min()), final_tcp=tcps[-1].round(4).tolist())
    if env.task.name != "push_buttons":
        return row
    first = env.task.positions[pb.ORDER[0]]
    d = np.hypot(*(tcps[:, :2] - first[:2]).T)
    i = int(np.argmin(d))
    return {**row, "closest_to_first_button_mm": float(d[i] * 1000), "height_there_m": float(tcps[i, 2]),
            "closest_at_step": i}
