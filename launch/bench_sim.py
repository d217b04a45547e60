"""Measure the simulator's costs on this machine; writes results/bench_sim.json.

    python launch/bench_sim.py --episodes 8

Render ms/frame (wrist camera), env step ms (control + render), collect throughput in
frames/s with 1 and 2 worker processes, and evaluation seconds per trial with the
expert-backed fake policy (no model inference).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from absl import app, flags

_TASK = flags.DEFINE_string("task", "push_buttons", "task[:variant]")
_EPISODES = flags.DEFINE_integer("episodes", 8, "episodes per collect measurement")
_IMAGE_SIZE = flags.DEFINE_integer("image_size", 96, "camera resolution")
_OUT = flags.DEFINE_string("out", "results/bench_sim.json", "JSON file to write")


def main(argv) -> None:
    del argv
    from sage_jax.sim import make_env
    from sage_jax.sim.collect_lib import collect
    from sage_jax.sim.evaluate_lib import evaluate
    from sage_jax.sim.fake_policy import ExpertPolicy

    task, size = _TASK.value, _IMAGE_SIZE.value
    report = {"task": task, "image_size": size, "cpus": os.cpu_count(), "load_avg_start": os.getloadavg()}
    env = make_env(task, image_size=size)
    env.reset(seed=0)
    env.observe()
    t = time.perf_counter()
    for _ in range(200):
        env.observe()
    report["render_ms_per_frame"] = (time.perf_counter() - t) / 200 * 1e3
    a = np.r_[env.tcp_pose(), 0.0]
    t = time.perf_counter()
    for i in range(100):
        a[0] += 0.001 * (1 if i < 50 else -1)
        env.step(a)
    report["env_step_ms"] = (time.perf_counter() - t) / 100 * 1e3
    policy = ExpertPolicy(env)
    s = evaluate(policy, task, trials=5, env=env, log=lambda m: None)
    report["eval_seconds_per_trial_fake_policy"] = s["seconds_per_trial"]
    report["eval_steps_per_trial"] = float(np.mean([r["steps"] for r in s["per_trial"]]))
    tmp = Path(tempfile.mkdtemp(prefix="bench_collect_"))
    try:
        for workers in (1, 2):
            r = collect(task, _EPISODES.value, tmp / f"w{workers}", workers=workers, image_size=size,
                        log=lambda m: None)
            report[f"collect_frames_per_s_{workers}_worker"] = r["frames_per_s"]
            report[f"collect_seconds_{workers}_worker"] = r["seconds"]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    report["load_avg_end"] = os.getloadavg()
    out = Path(_OUT.value)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    app.run(main)
