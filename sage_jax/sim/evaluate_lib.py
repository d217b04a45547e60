"""Closed-loop evaluation of any `PolicyLike` in simulation (the paper's protocol, DESIGN §6).

    from sage_jax.sim.evaluate_lib import evaluate
    summary = evaluate(policy, "push_buttons:distracting", trials=20, out="runs/eval")

Per trial: reset the scene and ``policy.reset(seed=...)`` from the trial's seed (so a trial replays alone,
as `trial_trace` does), then every step ``policy.step(obs, sample_chunk=...)``; a chunk is requested
every ``steps_per_chunk`` steps (default ``spec.n_action_steps``, as ``run_robot --steps_per_chunk``
on the robot) and executed row by row. Writes ``results.md`` and ``results.json`` (per-stage
cumulative success: success at stage i = share of trials that completed stages 1..i in order),
``timelines/trial_NNN.png`` and, with ``video``, ``videos/trial_NNN.mp4``.

Protocols: standard; ``endless`` (sort_blocks: consecutive correct grasps until the first
wrong one or 50); ``inject_states`` (the causality test: the policy's stage input is
replaced, segment by segment, by the given stage ids; wrong-order actions do not end the
trial, and the report gives the share of grasps/presses that follow the injected state).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

import cv2
import numpy as np

from sage_jax.policy_api import check_steps_per_chunk
from sage_jax.sim.registry import ENDLESS_VARIANTS, is_endless, parse_task
from sage_jax.sim.timeline import draw_timeline, save_png


class SpecMismatch(ValueError):
    """A checkpoint's observation/action spec does not fit the task."""


def check_spec(policy_spec, env_spec) -> None:
    """Refuse a policy whose cameras, proprio/action dims, fps, task or stage count differ from the env's."""
    problems = []
    if policy_spec.task != env_spec.task:
        problems.append(f"task {policy_spec.task!r} != {env_spec.task!r}")
    if abs(float(policy_spec.fps) - float(env_spec.fps)) > 1e-6:
        problems.append(f"fps {policy_spec.fps:g} != {env_spec.fps:g}")
    pc = {k: tuple(int(x) for x in v) for k, v in policy_spec.cameras.items()}
    ec = {k: tuple(int(x) for x in v) for k, v in env_spec.cameras.items()}
    if pc != ec:
        problems.append(f"cameras {pc} != {ec}")
    if int(policy_spec.proprio_dim) != int(env_spec.proprio_dim):
        problems.append(f"proprio_dim {policy_spec.proprio_dim} != {env_spec.proprio_dim}")
    if int(policy_spec.action_dim) != int(env_spec.action_dim):
        problems.append(f"action_dim {policy_spec.action_dim} != {env_spec.action_dim}")
    if len(policy_spec.stage_names) != len(env_spec.stage_names):
        problems.append(f"{len(policy_spec.stage_names)} stages != {len(env_spec.stage_names)}")
    if problems:
        raise SpecMismatch("checkpoint does not match the task (" + "; ".join(problems) + ")\n"
                           f"  checkpoint: {policy_spec.describe()}\n  task:       {env_spec.describe()}")


def parse_inject_states(text: str | Sequence[int] | None, num_stages: int) -> list[int] | None:
    if text is None or (isinstance(text, str) and not text.strip()):
        return None
    try:
        seq = [int(x) for x in (text.replace(",", " ").split() if isinstance(text, str) else text)]
    except ValueError as e:
        raise ValueError(f"flag --inject_states: expected stage ids separated by spaces, got {text!r}") from e
    bad = [s for s in seq if not 0 <= s < num_stages]
    if bad:
        raise ValueError(f"flag --inject_states: stage ids must be in [0, {num_stages}), got {bad}")
    return seq


def evaluation_seed(seed: int, trial: int) -> int:
    """Trial seeds, disjoint by construction from the collector's (seed, index, attempt) streams."""
    return int(np.random.SeedSequence([int(seed), int(trial), 2**20]).generate_state(1)[0] & 0x7FFFFFFF)


def _segment(task) -> int:
    """Which injected entry applies now: presses (push_buttons), placements (sort_blocks), stages (else)."""
    if task.name == "push_buttons":
        return sum(k == "press" for k, _, _ in task.events)
    if task.name == "sort_blocks":
        return sum(k == "place" for k, _, _ in task.events)
    return task.completed


def _achieved(task) -> list[int]:
    """What the robot did, segment by segment, in stage-id terms (-1: a distractor)."""
    if task.name == "push_buttons":
        from sage_jax.sim.tasks.push_buttons import ORDER
        return [ORDER.index(w) if w in ORDER else -1 for k, w, _ in task.events if k == "press"]
    if task.name == "sort_blocks":
        ids = {"red": 0, "blue": 1}
        return [ids.get(task.colour(w), -1) for k, w, _ in task.events if k == "grasp"]
    return []


def run_trial(env, policy, seed: int, max_steps: int, inject: Sequence[int] | None = None,
              keep_frames: bool = False, steps_per_chunk: int | None = None) -> dict:
    spec = policy.spec
    n_act = check_steps_per_chunk(steps_per_chunk, spec)
    obs = env.reset(seed=seed)
    env.task.strict = inject is None
    policy.reset(seed=seed)  # the trial's chunks depend on its seed alone: a trial replays by itself
    probs, truth, frames = [], [], []
    chunk, idx = None, 0
    t0 = time.time()
    res = None
    policy_error = ""
    for t in range(max_steps):
        inject_stage = None
        if inject is not None:
            seg = _segment(env.task)
            if seg >= len(inject):
                break
            inject_stage = int(inject[seg])
        want = chunk is None or idx >= len(chunk) or t % n_act == 0
        out = policy.step(obs, sample_chunk=want, inject_stage=inject_stage)
        if want:
            if out.action_chunk is None or len(out.action_chunk) == 0:
                raise ValueError("policy.step(sample_chunk=True) returned no action chunk")
            chunk, idx = np.asarray(out.action_chunk, np.float32), 0
        truth.append(env.status()[0])
        probs.append(np.asarray(out.stage_probs, np.float32).reshape(-1))
        if keep_frames:
            frames.append(obs["rgb"]["camera0"])
        action = chunk[idx]
        idx += 1
        if action.shape != (env.spec.action_dim,) or not np.all(np.isfinite(action)):
            policy_error = f"policy produced an invalid action {action.tolist()} at step {t}"
            break
        res = env.step(action)
        obs = res.obs
        if res.done and inject is None:  # with injection the trial runs through the whole sequence
            break
    _, completed, failed, _ = env.status()
    task = env.task
    result = {
        "seed": int(seed),
        "stages_completed": int(completed),
        "failed": bool(failed or policy_error),
        "success": bool(task.succeeded and not policy_error),
        "steps": len(truth),
        "seconds": time.time() - t0,
        "failure_reason": policy_error or task.failure_reason,
        "stage_probs": np.stack(probs) if probs else np.zeros((0, spec.num_stages), np.float32),
        "truth": np.asarray(truth, np.int32),
    }
    if task.name == "sort_blocks":
        result["correct_grasps"] = int(min(task.correct_grasps, 50))
    if inject is not None:
        achieved = _achieved(task)[:len(inject)]
        result["injected"] = list(inject)
        result["achieved"] = achieved
        result["matches"] = int(sum(a % 2 == i % 2 if task.name == "sort_blocks" else a == i
                                    for a, i in zip(achieved, inject) if a >= 0))
    if keep_frames:
        result["frames"] = frames
    return result


def cumulative_success(stages_completed: Sequence[int], num_stages: int) -> list[float]:
    n = max(len(stages_completed), 1)
    return [sum(c >= i for c in stages_completed) / n for i in range(1, num_stages + 1)]


def _write_video(path: Path, frames: list[np.ndarray], truth, probs, stage_names, fps: float) -> None:
    scale = 4
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w * scale, h * scale))
    if not writer.isOpened():
        raise OSError(f"could not open {path} for writing (cv2.VideoWriter, mp4v)")
    for t, f in enumerate(frames):
        img = cv2.resize(cv2.cvtColor(f, cv2.COLOR_RGB2BGR), (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
        pred = int(np.argmax(probs[t])) if len(probs[t]) else -1
        text = f"t={t} truth={stage_names[truth[t]]} pred={stage_names[pred] if pred >= 0 else '?'}"
        cv2.putText(img, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        writer.write(img)
    writer.release()


def _markdown(summary: dict) -> str:
    names = summary["stage_names"]
    lines = [f"# Evaluation: {summary['task_name']}", "",
             f"checkpoint: `{summary.get('checkpoint') or '-'}`, trials: {summary['trials']}, "
             f"protocol: {summary['protocol']}, seconds per trial: {summary['seconds_per_trial']:.2f}"
             + (f", guidance w: {summary['sampling']['guidance_scale']:g}, denoising steps: "
                f"{summary['sampling']['inference_steps']}" if summary.get("sampling") else "")
             + (f", guided steps: t >= {summary['sampling']['guidance_min_noise']:g} of the chain"
                if (summary.get("sampling") or {}).get("guidance_min_noise") else "")
             + f", a chunk every {summary['steps_per_chunk']} steps"
             + (f", weights: {summary['weights_dtype']}" if summary.get("weights_dtype", "float32") != "float32" else ""),
             ""]
    lines += ["| task | " + " | ".join(f"{i + 1}: {n}" for i, n in enumerate(names)) + " |",
              "|---|" + "---|" * len(names),
              f"| {summary['task_name']} | " + " | ".join(f"{s:.2f}" for s in summary["cumulative_success"]) + " |", ""]
    if "endless" in summary:
        e = summary["endless"]
        lines += [f"endless: consecutive correct grasps per trial {e['correct_grasps']}, mean {e['mean']:.1f} / {e.get('goal', 50)}", ""]
    if "inject" in summary:
        i = summary["inject"]
        lines += [f"state injection {i['sequence']}: {i['matches']}/{i['segments']} grasps/presses followed the "
                  f"injected state ({i['match_rate']:.2f})", ""]
    lines += ["Success at stage i: share of trials that completed stages 1..i in order.", ""]
    return "\n".join(lines)


def evaluate(policy, task: str, trials: int = 20, out=None, *, video: bool = False, endless: bool = False,
             inject_states=None, max_steps: int | None = None, seed: int = 0, env=None,
             checkpoint: str | None = None, log: Callable[[str], None] | None = None,
             steps_per_chunk: int | None = None) -> dict:
    """Run ``trials`` closed-loop trials of ``policy`` on ``task[:variant]``; write results under ``out``.

    ``steps_per_chunk``: sample a new chunk every this many steps (default: ``spec.n_action_steps``).
    """
    from sage_jax.sim import make_env

    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    name, variant = parse_task(task)
    if endless:
        if name != "sort_blocks":
            raise ValueError(f"flag --endless: the endless protocol exists for sort_blocks only, not {name!r}")
        if variant is not None and not is_endless(name, variant):
            raise ValueError(f"flag --endless: cannot combine with variant {variant!r} (the endless variants: "
                             f"{', '.join(ENDLESS_VARIANTS[name])})")
        variant = variant or "endless"
    endless = is_endless(name, variant)
    if env is None:
        cam = dict(policy.spec.cameras).get("camera0")
        size = int(cam[0]) if cam is not None and int(cam[0]) == int(cam[1]) else 96
        env = make_env(name, variant, image_size=size)
    check_spec(policy.spec, env.spec)
    steps_per_chunk = check_steps_per_chunk(steps_per_chunk, policy.spec)
    inject = parse_inject_states(inject_states, env.spec.num_stages)
    max_steps = int(max_steps or env.task.max_steps)
    out = Path(out) if out is not None else None
    if out is not None:
        (out / "timelines").mkdir(parents=True, exist_ok=True)
        if video:
            (out / "videos").mkdir(parents=True, exist_ok=True)
    per_trial = []
    task_name = name if variant is None else f"{name}:{variant}"
    t_start = time.time()
    for i in range(int(trials)):
        r = run_trial(env, policy, evaluation_seed(seed, i), max_steps, inject, keep_frames=video and out is not None,
                      steps_per_chunk=steps_per_chunk)
        # an endless trial counts placements past the 4 stages: "12 placements", not "12/4 stages"
        progress = (f"{r['stages_completed']} placements" if endless
                    else f"{r['stages_completed']}/{env.spec.num_stages} stages")
        if out is not None:
            title = (f"{task_name} trial {i} seed {r['seed']}: {progress}"
                     + (f", failed: {r['failure_reason']}" if r["failed"] else ""))
            save_png(out / "timelines" / f"trial_{i:03d}.png",
                     draw_timeline(r["stage_probs"], r["truth"], env.spec.stage_names, title))
            if video and r.get("frames"):
                _write_video(out / "videos" / f"trial_{i:03d}.mp4", r.pop("frames"), r["truth"], r["stage_probs"],
                             env.spec.stage_names, env.spec.fps)
        r.pop("frames", None)
        # a policy without a stage estimate (the DP baseline) reports uniform probabilities: no accuracy
        acc = np.mean([np.argmax(p) == g for p, g in zip(r["stage_probs"], r["truth"])]) if r["steps"] else 0.0
        r["stage_accuracy"] = float(acc) if getattr(policy, "has_stage_estimate", True) else None
        r.pop("stage_probs")
        r.pop("truth")
        per_trial.append(r)
        log(f"evaluate {task_name}: trial {i + 1}/{trials}: {progress}"
            + (f", {r['correct_grasps']} correct grasps" if endless else "")
            + (f", failed ({r['failure_reason']})" if r["failed"] else "") + f", {r['seconds']:.1f} s")
    completed = [r["stages_completed"] for r in per_trial]
    summary = {
        "task": name, "variant": variant, "task_name": task_name, "checkpoint": checkpoint,
        "protocol": "endless" if endless else ("inject_states" if inject is not None else "standard"),
        "trials": int(trials), "seed": int(seed), "max_steps": max_steps, "steps_per_chunk": steps_per_chunk,
        "stage_names": list(env.spec.stage_names),
        "cumulative_success": cumulative_success(completed, env.spec.num_stages) if not endless else
        cumulative_success([min(c, env.spec.num_stages) for c in completed], env.spec.num_stages),
        "seconds_per_trial": float(np.mean([r["seconds"] for r in per_trial])) if per_trial else 0.0,
        "seconds_total": time.time() - t_start,
        "policy_spec": policy.spec.to_json() if hasattr(policy.spec, "to_json") else None,
        "sampling": dataclasses.asdict(policy.sampling) if dataclasses.is_dataclass(getattr(policy, "sampling", None))
        else None,
        "weights_dtype": getattr(policy, "weights_dtype", "float32"),
        "per_trial": per_trial,
    }
    members = (getattr(policy, "assets", None) or {}).get("members")
    if members:  # a seed ensemble (sage_jax.policy_ensemble): its checkpoints and their steps
        summary["ensemble"] = {"members": list(members), "steps": list(policy.assets.get("member_steps", [])),
                               "combine": policy.assets.get("combine")}
    if endless:
        g = [r.get("correct_grasps", 0) for r in per_trial]
        summary["endless"] = {"correct_grasps": g, "mean": float(np.mean(g)) if g else 0.0,
                              "goal": int(env.task.goal)}
    if inject is not None:
        segs = sum(len(r["achieved"]) for r in per_trial)
        matches = sum(r["matches"] for r in per_trial)
        summary["inject"] = {"sequence": inject, "segments": segs, "matches": matches,
                             "match_rate": matches / segs if segs else 0.0}
    if out is not None:
        (out / "results.json").write_text(json.dumps(summary, indent=1) + "\n")
        (out / "results.md").write_text(_markdown(summary))
    return summary
