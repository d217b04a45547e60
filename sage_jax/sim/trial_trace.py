"""Where a policy went in a closed-loop trial (launch/trial_trace.py prints these per trial).

For every task: the frames spent in each predicted stage, the task's event log (grasps, drops,
placements, presses, stage completions, with the step of each), the lowest TCP height and the final
TCP position. For push_buttons also the closest approach to the first button (in the table plane, with
the TCP height there). For sort_blocks every close command ("closes"): its step, the nearest
block on the table, that block's centre in the TCP frame (mm: across the jaws, along them, height), the
same in the frame of the TCP target that the close command itself gave ("aimed_mm": where the policy
meant to close), the yaw between the jaws and the block's nearest face pair (degrees), whether the close
held a block, and where the grasp was decided ("decided": the nearest block's centre in the TCP frame,
mm, in the substep where the closing jaws passed the block's width, which is what `SimEnv._try_grasp`
holds to its 22 mm rule, with its control step: from open, the jaws take 1-2 steps to reach a block's
width, and the arm goes on moving to the targets of those steps, so the three offsets differ). A close
that never reached the block's width (the policy opened again first) has no "decided"."""

from __future__ import annotations

import numpy as np

from sage_jax.sim import ur5_kinematics as kin


CLOSE_BELOW = 0.06  # a commanded gripper width below this (m), from above it, is a close command


def _close_attempt(env, step: int, action) -> dict:
    """Where the jaws were, relative to the nearest block on the table, when a close was commanded, and
    where the close's own TCP target put that block ("aimed_mm", the same axes)."""
    T = env.tcp_matrix()
    blocks = env.task.table_blocks()
    if not blocks:
        return {"step": step, "block": None}
    d = [np.linalg.norm(env.body_pos(b)[:2] - T[:2, 3]) for b in blocks]
    b = blocks[int(np.argmin(d))]
    local = T[:3, :3].T @ (env.body_pos(b) - T[:3, 3])
    target = kin.pose_to_matrix(np.asarray(action[:6], np.float64))
    aimed = target[:3, :3].T @ (env.body_pos(b) - target[:3, 3])
    block_yaw = env.body_yaw(b)
    tool_yaw = np.arctan2(T[1, 0], T[0, 0])
    off = (tool_yaw - block_yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4
    return {"step": step, "block": b, "offset_mm": (local * 1000).round(1).tolist(),
            "aimed_mm": (aimed * 1000).round(1).tolist(), "yaw_off_deg": round(float(np.degrees(off)), 1)}


def attribute_closes(closes: list[dict], grasps: list[tuple[int, str]], checks: list[dict],
                     steps: int) -> list[dict]:
    """Give each close (``closes``, in order, each with the control step of its command) the grasp it held
    (``grasps``: (step, block) of the task's grasp events) and the decision its jaws met (``checks``:
    `SimEnv.grasp_checks`). Events and decisions carry the index of the control step whose action they
    happened in (`SimEnv.step` counts after the physics), so a close owns those from its own step up to, not
    including, the next close's step (``steps``, the trial's length, for the last). Returns ``closes``."""
    for i, c in enumerate(closes):
        until = closes[i + 1]["step"] if i + 1 < len(closes) else steps
        c["held"] = next((w for at, w in grasps if c["step"] <= at < until), None)
        decided = [g for g in checks if c["step"] <= g["step"] < until]
        if decided:
            c["decided"] = {"step": decided[0]["step"], "block": decided[0]["object"],
                            "offset_mm": decided[0]["offset_mm"]}
    return closes


def trace(env, policy, seed: int, steps_per_chunk: int | None = None) -> dict:
    """One trial of ``policy`` on scene ``seed`` of ``env``, traced (``steps_per_chunk`` as in `evaluate`)."""
    from sage_jax.sim.evaluate_lib import run_trial
    from sage_jax.sim.tasks import push_buttons as pb

    tcps, closes = [], []
    step = env.step
    sorting = env.task.name == "sort_blocks"

    def logged(action):
        closing = sorting and action[6] < CLOSE_BELOW <= env.arm.target_width and env.attached is None
        if closing:
            closes.append(_close_attempt(env, len(tcps), action))
        res = step(action)
        tcps.append(env.tcp_pose()[:3].copy())
        return res

    env.step = logged
    try:
        r = run_trial(env, policy, seed, env.task.max_steps, steps_per_chunk=steps_per_chunk)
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
    if sorting:
        grasps = [(int(at), str(what)) for kind, what, at in env.task.events if kind == "grasp"]
        row["closes"] = attribute_closes(closes, grasps, env.grasp_checks, len(tcps))
    if env.task.name != "push_buttons":
        return row
    first = env.task.positions[pb.ORDER[0]]
    d = np.hypot(*(tcps[:, :2] - first[:2]).T)
    i = int(np.argmin(d))
    return {**row, "closest_to_first_button_mm": float(d[i] * 1000), "height_there_m": float(tcps[i, 2]),
            "closest_at_step": i}
