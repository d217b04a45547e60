"""Train-step time of configs/sim_cpu.py, the config of launch/paper_table.sh's runs, and the minutes a
6000-step run takes at that speed (the issue's budget: 45 minutes a run on this machine).

    python launch/bench_sim_train.py --out bench_results/bench_sim_train.json
    python launch/bench_sim_train.py --variants sage,sage_all_frames --rounds 6

Variants (each compiled once, then timed in interleaved rounds in one process, so that a slower
stretch of a shared machine falls on all of them alike):
  sage             the config as it is (train.vision_grad_frames from configs/sim_cpu.py)
  sage_all_frames  the same with train.vision_grad_frames=0 (the encoder differentiated on every frame)
  dp               the Diffusion Policy baseline (model.use_state=False: window 1, two frames a sample)
  sage_bf16        the config with model.matmul_dtype=bfloat16 (bfloat16 operands, float32 sums)

Inputs are random tensors of push_buttons' shapes (64 x 64 wrist images, 7-D proprio and action as
10-D with the 6-D rotation, 3 stages). The training loop adds little to the step (its batches are built
in a background thread; measured: the same ms per step with prefetched batches as with one fixed batch).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

STORED_DIM = 7  # push_buttons' proprio and action: xyz, axis-angle, gripper (10-D in the model, rot6d)
NUM_STAGES = 3
IMAGE = 64
RUN_STEPS = 6000


def load_config(arg=None):
    spec = importlib.util.spec_from_file_location("sim_cpu", ROOT / "configs" / "sim_cpu.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.get_config(arg)


def variant_config(name: str):
    c = load_config()
    if name == "sage_all_frames":
        c.train.vision_grad_frames = 0
    elif name == "dp":
        c.model.use_state = False
    elif name == "sage_bf16":
        c.model.matmul_dtype = "bfloat16"
    elif name != "sage":
        raise ValueError(f"--variants: unknown variant {name!r}; expected sage, sage_all_frames, dp or sage_bf16")
    return c


def build_step(config):
    import jax
    import jax.numpy as jnp
    import numpy as np
    from sage_jax.models import diffusion
    from sage_jax.models.sage import SAGE, init_params
    from sage_jax.training import builder
    from sage_jax.training.optimizer import make_optimizer
    from sage_jax.training.state import create_train_state
    from sage_jax.training.step import make_train_step

    # the model training builds, from a stand-in for a push_buttons dataset's spec
    dataset = builder.DatasetShapes(root="(bench: push_buttons shapes)", cameras={"camera0": (IMAGE, IMAGE, 3)},
                                     proprio_dim=STORED_DIM, action_dim=STORED_DIM, num_stages=NUM_STAGES)
    spec = builder.model_spec_from_config(config, dataset)
    model = SAGE(spec)
    tx = make_optimizer(config.train)
    init = lambda r: create_train_state(init_params(model, r, {"camera0": (IMAGE, IMAGE, 3)}), tx,  # noqa: E731
                                        ema=bool(config.train.ema))
    state = jax.jit(init)(jax.random.PRNGKey(0))
    b = int(config.train.batch_size)
    window = int(config.data.window) if spec.use_state else 1  # as sage_jax.training.loop
    frames = window + spec.n_obs_steps - 1
    rng = np.random.default_rng(0)
    batch = {"images": {"camera0": jnp.asarray(rng.integers(0, 255, (b, frames, IMAGE, IMAGE, 3), dtype=np.uint8))},
             "proprio": jnp.asarray(rng.uniform(-1, 1, (b, frames, spec.proprio_dim)).astype(np.float32)),
             "action": jnp.asarray(rng.uniform(-1, 1, (b, 1, spec.horizon, spec.action_dim)).astype(np.float32)),
             "stage": jnp.asarray(np.eye(NUM_STAGES, dtype=np.float32)[rng.integers(0, NUM_STAGES, (b, window))]),
             "stage_prev": jnp.asarray(np.eye(NUM_STAGES, dtype=np.float32)[rng.integers(0, NUM_STAGES, b)])}
    step = jax.jit(make_train_step(model, diffusion.make_schedule(int(config.diffusion.train_timesteps)), tx,
                                   builder.loss_config_from(config)), donate_argnums=(0,))
    t0 = time.perf_counter()
    compiled = step.lower(state, batch, jax.random.PRNGKey(1)).compile()
    info = {"batch": b, "frames_per_sample": frames, "vision_grad_frames": int(config.train.vision_grad_frames),
            "use_state": spec.use_state, "compile_s": round(time.perf_counter() - t0, 1)}
    return compiled, state, batch, info


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variants", default="sage,sage_all_frames,dp")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds")
    ap.add_argument("--steps", type=int, default=5, help="timed steps per variant per round")
    ap.add_argument("--out", default="bench_results/bench_sim_train.json")
    args = ap.parse_args()
    import jax

    names = [v for v in args.variants.split(",") if v]
    runs = {}
    for name in names:
        compiled, state, batch, info = build_step(variant_config(name))
        for _ in range(2):  # warm-up
            state, metrics = compiled(state, batch, jax.random.PRNGKey(1))
        jax.block_until_ready(metrics)
        runs[name] = {"fn": compiled, "state": state, "batch": batch, "info": info, "ms": []}
        print(f"[bench_sim_train] {name}: compiled in {info['compile_s']} s", file=sys.stderr, flush=True)
    for r in range(args.rounds):
        for name in names:
            run = runs[name]
            state = run["state"]
            for _ in range(args.steps):
                t0 = time.perf_counter()
                state, metrics = run["fn"](state, run["batch"], jax.random.PRNGKey(1))
                jax.block_until_ready(metrics)
                run["ms"].append((time.perf_counter() - t0) * 1e3)
            run["state"] = state
        print(f"[bench_sim_train] round {r + 1}/{args.rounds}: " + ", ".join(
            f"{n} {statistics.median(runs[n]['ms'][-args.steps:]):.0f} ms" for n in names), file=sys.stderr, flush=True)
    report = {"config": "configs/sim_cpu.py", "task_shapes": "push_buttons, 64 x 64, 1 camera", "cpus": os.cpu_count(),
              "jax": jax.__version__, "backend": jax.default_backend(), "rounds": args.rounds,
              "steps_per_round": args.steps, "date": time.strftime("%Y-%m-%d %H:%M"), "variants": {}}
    for name in names:
        ms = sorted(runs[name]["ms"])
        med = statistics.median(ms)
        report["variants"][name] = {**runs[name]["info"], "median_ms": round(med, 1), "min_ms": round(ms[0], 1),
                                    "p90_ms": round(ms[int(0.9 * (len(ms) - 1))], 1),
                                    "steps_per_s": round(1e3 / med, 2),
                                    f"minutes_for_{RUN_STEPS}_steps": round(RUN_STEPS * med / 6e4, 1)}
    print(json.dumps(report, indent=1))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
