"""Core benchmark for configs/dp_reference.py: train-step time, guided policy_step latency,
parameter counts, peak RSS, model FLOPs and the fraction of a measured float32 GEMM rate.

    python launch/bench_core.py --out bench_core.json            # everything (each part in its own process)
    python launch/bench_core.py --part train --batch 64           # one part, prints JSON

Inputs are random tensors of the reference shapes (96 x 96 images cropped to 84, 7-D state and action),
like the peer benchmark (shared/bench/peer_lerobot_dp.py).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sage_jax.models.precision import MATMUL_DTYPES, WEIGHTS_DTYPES  # noqa: E402  (no jax import at module level)
from sage_jax.training import host_memory  # noqa: E402  (no jax import at module level)


def summarize(times):
    ms = sorted(t * 1e3 for t in times)
    return {"n": len(ms), "median_ms": round(statistics.median(ms), 2), "min_ms": round(ms[0], 2),
            "max_ms": round(ms[-1], 2), "p90_ms": round(ms[min(len(ms) - 1, int(0.9 * len(ms)))], 2)}


def load_config(arg):
    import importlib.util
    spec = importlib.util.spec_from_file_location("dp_reference", ROOT / "configs" / "dp_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.get_config(arg)


def build(config, use_state: bool):
    """The model sage_jax.train builds from CONFIG, for a stand-in of a dataset of the reference shapes
    (one 96 x 96 camera, 7-D state and action, 3 stages)."""
    from sage_jax.models.sage import SAGE
    from sage_jax.training import builder
    config.model.use_state = bool(use_state)
    dataset = builder.DatasetShapes(root="(bench: reference shapes)", cameras={"camera0": (96, 96, 3)},
                                     proprio_dim=7, action_dim=7, num_stages=3)
    return SAGE(builder.model_spec_from_config(config, dataset))


def param_counts(params) -> dict:
    import numpy as np
    import jax
    out = {}
    for k, v in params.items():
        out[k] = int(sum(np.prod(x.shape) for x in jax.tree.leaves(v)))
    out["total"] = sum(out.values())
    return out


def gemm_rate(n: int = 2048, iters: int = 10) -> float:
    import jax
    import jax.numpy as jnp
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    f = jax.jit(lambda x, y: x @ y)
    f(a, a).block_until_ready()
    ts = []
    for _ in range(iters):
        t0 = time.perf_counter()
        f(a, a).block_until_ready()
        ts.append(time.perf_counter() - t0)
    return 2 * n ** 3 / statistics.median(ts) / 1e9


RECIPES = {
    # DESIGN §5 as sage_jax.train runs it: AdamW, cosine warm-up, clipping at norm 10, EMA of the weights
    "full": {},
    # what the peer benchmark times (shared/bench/peer_lerobot_dp.py: "no grad clipping, no LR scheduler"
    # and LeRobot keeps no EMA): AdamW alone, as --config.train.grad_clip=0 --config.train.ema=False
    "peer": {"grad_clip": 0.0, "ema": False},
}


def part_train(config, batch: int, iters: int, warmup: int, use_state: bool, recipe: str = "full",
               matmul_dtype: str = "float32", vision_remat: bool | None = None) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np
    from sage_jax.models import diffusion
    from sage_jax.models.sage import init_params
    from sage_jax.training import builder
    from sage_jax.training.optimizer import make_optimizer
    from sage_jax.training.state import create_train_state
    from sage_jax.training.step import make_train_step

    config.model.matmul_dtype = matmul_dtype
    if vision_remat is not None:
        config.model.vision.remat = bool(vision_remat)
    model = build(config, use_state)
    s = model.spec
    crop = config.data.crop
    config.train.steps = 1000
    config.train.update(RECIPES[recipe])
    tx = make_optimizer(config.train)
    # as sage_jax.training.loop does: the train step compiled first, the compiler's freed heap handed back
    # to the OS, then the whole train state made by one jitted program
    init = lambda r: create_train_state(init_params(model, r, {"camera0": (crop, crop, 3)}), tx,  # noqa: E731
                                        ema=bool(config.train.ema))
    abstract_state = jax.eval_shape(init, jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    frames = s.n_obs_steps  # window L = 1
    b = {"images": {"camera0": jnp.asarray(rng.integers(0, 255, (batch, frames, 96, 96, 3), dtype=np.uint8))},
         "proprio": jnp.asarray(rng.uniform(-1, 1, (batch, frames, 7)).astype(np.float32)),
         "action": jnp.asarray(rng.uniform(-1, 1, (batch, 1, s.horizon, 7)).astype(np.float32)),
         "stage": jnp.asarray(np.eye(3, dtype=np.float32)[rng.integers(0, 3, (batch, 1))]),
         "stage_prev": jnp.asarray(np.eye(3, dtype=np.float32)[rng.integers(0, 3, batch)])}
    step = jax.jit(make_train_step(model, diffusion.make_schedule(100), tx, builder.loss_config_from(config)),
                   donate_argnums=(0,))
    key = jax.random.PRNGKey(1)
    t0 = time.perf_counter()
    compiled = step.lower(abstract_state, b, key).compile()
    compile_s = time.perf_counter() - t0
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    flops = float(cost.get("flops", float("nan"))) if cost else float("nan")
    mem = compiled.memory_analysis()
    xla_mb = ({"arguments": round(mem.argument_size_in_bytes / 2 ** 20, 1),
               "temporaries": round(mem.temp_size_in_bytes / 2 ** 20, 1)} if mem is not None else None)
    peak_compile = host_memory.peak_rss_mb()
    host_memory.release_freed_memory()
    state = jax.jit(init)(jax.random.PRNGKey(0))
    counts = param_counts(state.params)
    host_memory.release_freed_memory()
    rss_state = host_memory.rss_mb()
    times, rss_steps = [], []
    for i in range(warmup + iters):
        t0 = time.perf_counter()
        state, metrics = compiled(state, b, key)
        jax.block_until_ready(metrics)
        rss_steps.append(host_memory.rss_mb())
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    summary = summarize(times)
    return {"batch": batch, "use_state": use_state, "recipe": recipe, "matmul_dtype": matmul_dtype,
            "vision_remat": bool(config.model.vision.remat),
            "compile_s": round(compile_s, 1), **summary,
            "samples_per_s": round(batch / (summary["median_ms"] / 1e3), 2), "flops_per_step": flops,
            "achieved_gflops": round(flops / (summary["median_ms"] / 1e3) / 1e9, 1), "params": counts,
            "peak_rss_mb": round(host_memory.peak_rss_mb(), 1),
            "rss_mb": {"peak_through_compile": round(peak_compile, 1), "with_train_state": round(rss_state, 1),
                       "training_max": round(max(rss_steps), 1)},
            "xla_buffers_mb": xla_mb}


def part_infer(config, iters: int, warmup: int, guided: bool, weights_dtype: str = "float32") -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np
    from sage_jax.inference import SamplingConfig, initial_carry, policy_step
    from sage_jax.models import diffusion
    from sage_jax.models.precision import inference_weights
    from sage_jax.models.sage import init_params

    model = build(config, True)
    crop = config.data.crop
    params = jax.jit(lambda r: init_params(model, r, {"camera0": (crop, crop, 3)}))(jax.random.PRNGKey(0))
    params = inference_weights(params, weights_dtype)  # as Policy.load(weights_dtype=...) does
    host_memory.release_freed_memory()
    schedule = diffusion.make_schedule(100)
    cfg = SamplingConfig(crop=crop, guidance_scale=1.0 if guided else 0.0, inference_steps=10)
    rng = np.random.default_rng(0)
    obs = {"images": {"camera0": jnp.asarray(rng.integers(0, 255, (1, 96, 96, 3), dtype=np.uint8))},
           "proprio": jnp.asarray(rng.uniform(-1, 1, (1, 7)).astype(np.float32))}
    carry = initial_carry(model)
    override = jnp.zeros((1, 3), jnp.float32)
    fn = jax.jit(lambda p, c, o, r, ov: policy_step(model, schedule, p, c, o, r, cfg, ov))
    compiled = fn.lower(params, carry, obs, jax.random.PRNGKey(0), override).compile()
    times = []
    for i in range(warmup + iters):
        t0 = time.perf_counter()
        carry, probs, chunk = compiled(params, carry, obs, jax.random.PRNGKey(i), override)
        chunk.block_until_ready()
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    return {"guided": guided, "weights_dtype": weights_dtype, "ddim_steps": 10, "batch": 1, **summarize(times),
            "peak_rss_mb": round(host_memory.peak_rss_mb(), 1)}


def run_part(args_list) -> dict:
    out = subprocess.run([sys.executable, __file__] + args_list, capture_output=True, text=True,
                         env={**os.environ, "JAX_PLATFORMS": os.environ.get("JAX_PLATFORMS", "")})
    if out.returncode != 0:
        raise RuntimeError(f"benchmark part {args_list} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--part", choices=["train", "infer", "gemm", "all"], default="all")
    ap.add_argument("--config_arg", default=None, help="argument of configs/dp_reference.py, e.g. 'tiny'")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--batches", default="64,16")
    ap.add_argument("--train_iters", type=int, default=8)
    ap.add_argument("--train_warmup", type=int, default=2)
    ap.add_argument("--infer_iters", type=int, default=20)
    ap.add_argument("--infer_warmup", type=int, default=3)
    ap.add_argument("--use_state", type=int, default=1)
    ap.add_argument("--recipe", choices=sorted(RECIPES), default="full",
                    help="training recipe of the train part: 'full' (clipping, EMA) or 'peer' (AdamW alone)")
    ap.add_argument("--matmul_dtype", choices=MATMUL_DTYPES, default="float32",
                    help="the train part's convolution matmuls (model.matmul_dtype)")
    ap.add_argument("--vision_remat", type=int, default=-1,
                    help="the train part's model.vision.remat: 0 or 1 (-1: the config's)")
    ap.add_argument("--guided", type=int, default=1)
    ap.add_argument("--weights_dtype", choices=WEIGHTS_DTYPES, default="float32",
                    help="the noise predictor's conv weights at inference (Policy.load(weights_dtype=...))")
    ap.add_argument("--out", default="bench_core.json")
    args = ap.parse_args()
    if args.part != "all":
        config = load_config(args.config_arg)
        if args.part == "train":
            res = part_train(config, args.batch, args.train_iters, args.train_warmup, bool(args.use_state),
                             args.recipe, args.matmul_dtype, None if args.vision_remat < 0 else args.vision_remat)
        elif args.part == "infer":
            res = part_infer(config, args.infer_iters, args.infer_warmup, bool(args.guided), args.weights_dtype)
        else:
            res = {"gemm_gflops": round(gemm_rate(), 1)}
        print(json.dumps(res))
        return
    import jax
    common = ["--config_arg", args.config_arg] if args.config_arg else []
    results = {"config": "configs/dp_reference.py" + (f":{args.config_arg}" if args.config_arg else ""),
               "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "jax": jax.__version__,
                           "backend": jax.default_backend(), "device": str(jax.devices()[0])}}
    print("measuring float32 GEMM rate ...", file=sys.stderr)
    results["gemm"] = run_part(["--part", "gemm"] + common)
    results["train"] = {}

    def train_row(name: str, bs: int, use_state: int, recipe: str = "full", matmul_dtype: str = "float32",
                  vision_remat: int = -1) -> None:
        print(f"train step {name} ...", file=sys.stderr)
        r = run_part(["--part", "train", "--batch", str(bs), "--use_state", str(use_state), "--recipe", recipe,
                      "--matmul_dtype", matmul_dtype, "--vision_remat", str(vision_remat),
                      "--train_iters", str(args.train_iters),
                      "--train_warmup", str(args.train_warmup)] + common)
        r["gemm_fraction"] = round(r["achieved_gflops"] / results["gemm"]["gemm_gflops"], 3)
        results["train"][name] = r
        print(json.dumps(r), file=sys.stderr)

    batches = [int(x) for x in args.batches.split(",")]
    for bs in batches:
        for use_state in (0, 1):
            train_row(f"{'sage' if use_state else 'dp'}_batch{bs}", bs, use_state)
    # Diffusion Policy with the peer's own recipe (AdamW alone), at the peer's largest batch
    train_row(f"dp_batch{max(batches)}_peer_recipe", max(batches), 0, "peer")
    # mixed precision (model.matmul_dtype="bfloat16"), beside the peer under torch.autocast (bench_core.sh)
    for bs in batches:
        train_row(f"sage_batch{bs}_bfloat16", bs, 1, matmul_dtype="bfloat16")
    train_row(f"dp_batch{max(batches)}_bfloat16", max(batches), 0, matmul_dtype="bfloat16")
    # the vision encoder's activations recomputed in the backward pass (model.vision.remat)
    for matmul_dtype in MATMUL_DTYPES:
        suffix = "" if matmul_dtype == "float32" else f"_{matmul_dtype}"
        train_row(f"sage_batch{max(batches)}{suffix}_remat", max(batches), 1, matmul_dtype=matmul_dtype, vision_remat=1)
    results["policy_step"] = {}
    for name, guided, weights_dtype in (("guided", 1, "float32"), ("unguided", 0, "float32"),
                                        ("guided_bfloat16", 1, "bfloat16"), ("guided_int8", 1, "int8")):
        print(f"policy_step {name} ...", file=sys.stderr)
        results["policy_step"][name] = run_part(
            ["--part", "infer", "--guided", str(guided), "--weights_dtype", weights_dtype,
             "--infer_iters", str(args.infer_iters), "--infer_warmup", str(args.infer_warmup)] + common)
    Path(args.out).write_text(json.dumps(results, indent=1) + "\n")
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
