"""Check that each task's scripted expert succeeds on >= 99 of 100 seeds; write expert_success.json.

    python launch/check_experts.py --seeds 100 --out results/expert_success.json
    python launch/check_experts.py --tasks push_buttons:distracting,sort_blocks:distracting,wipe_dish:distracting

The seeds are the collector's episode seeds (attempt 0), so this is the success rate of
first attempts in `python -m sage_jax.collect`. About 4 minutes for the three standard tasks
on one core.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from absl import app, flags

_TASKS = flags.DEFINE_list("tasks", ["push_buttons", "sort_blocks", "wipe_dish"], "task[:variant] names")
_SEEDS = flags.DEFINE_integer("seeds", 100, "seeds per task")
_OUT = flags.DEFINE_string("out", "results/expert_success.json", "JSON file to write")
_BOUNDARY = flags.DEFINE_string("boundary", "post_placement", "stage-boundary definition")
_REQUIRED = flags.DEFINE_float("required", 0.99, "success rate each task must reach")


def check(task: str, seeds: int, boundary: str = "post_placement") -> dict:
    from sage_jax.sim import make_env, make_expert
    from sage_jax.sim.collect_lib import episode_seed
    from sage_jax.sim.rollout import expert_episode

    env = make_env(task)
    t0 = time.time()
    results = []
    for i in range(seeds):
        s = episode_seed(0, i, 0)
        ep = expert_episode(env, make_expert(env, seed=s, boundary=boundary), s)
        results.append({k: ep["info"][k] for k in ("seed", "success", "stages_completed", "steps", "failure_reason")})
    env.close()
    ok = sum(r["success"] for r in results)
    steps = [r["steps"] for r in results]
    return {"task": task, "seeds": seeds, "successes": ok, "success_rate": ok / seeds,
            "steps_mean": sum(steps) / len(steps), "steps_min": min(steps), "steps_max": max(steps),
            "seconds": time.time() - t0, "failures": [r for r in results if not r["success"]]}


def main(argv) -> None:
    del argv
    report = {"seeds": _SEEDS.value, "required": _REQUIRED.value, "tasks": {}}
    for task in _TASKS.value:
        r = check(task, _SEEDS.value, _BOUNDARY.value)
        report["tasks"][task] = r
        print(f"{task}: {r['successes']}/{r['seeds']} successful, {r['steps_mean']:.0f} steps on average "
              f"({r['steps_min']}..{r['steps_max']}), {r['seconds']:.0f} s", flush=True)
    report["passed"] = all(r["success_rate"] >= _REQUIRED.value for r in report["tasks"].values())
    out = Path(_OUT.value)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    print(f"wrote {out}; passed: {report['passed']}")
    sys.exit(0 if report["passed"] else 1)


if __name__ == "__main__":
    app.run(main)
