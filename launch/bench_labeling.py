"""Benchmark of the labeling pipeline: core-set selection time and `apply` throughput -> JSON.

    python launch/bench_labeling.py --dataset data/sort_blocks --out bench_labeling.json
    # 64 px simulator frames on a CPU: the small models with a 56 px crop (the default crop is 84 px)
    python launch/bench_labeling.py --dataset data/sort_blocks --out bench_labeling.json --batch_episodes 8 \
        --config configs/autolabel.py:small,crop=56 --encoder_config configs/autolabel.py:encoder,small,crop=56

* core-set: frame features of every episode through the core-set encoder (configs/autolabel.py:encoder,
  untrained weights: the time does not depend on them), then Δ (jitted, blockwise) and the greedy
  selection, at frame stride 1 (every frame) and 2. Timed after one warm-up call (compile excluded;
  the compile time is reported apart).
* apply: frames/s of the auto-label model's scanned recurrence (configs/autolabel.py) over --apply_episodes
  episodes, batches of --batch_episodes; 'warm' excludes calls that compiled.
Without --dataset a synthetic dataset of --episodes episodes is made in a temporary directory.
"""

from __future__ import annotations

import json
import platform
import sys
import tempfile
import time
from pathlib import Path

from absl import app, flags
from ml_collections import config_flags

_DATASET = flags.DEFINE_string("dataset", None, "dataset directory (default: synthetic)")
_EPISODES = flags.DEFINE_integer("episodes", 157, "synthetic episodes when --dataset is not given")
_OUT = flags.DEFINE_string("out", "bench_labeling.json", "output JSON")
_BUDGET = flags.DEFINE_integer("budget", 20, "selection budget")
_APPLY_EPISODES = flags.DEFINE_integer("apply_episodes", 16, "episodes for the apply throughput")
_BATCH = flags.DEFINE_integer("batch_episodes", 4, "episodes per recurrence call")
_RANDOM_DIM = flags.DEFINE_integer("random_feature_dim", 0, "also time Δ on random features of this dimension "
                                   "(same episode lengths; e.g. 74 = the default encoder's frame feature)")
_STRIDES = flags.DEFINE_list("frame_strides", ["1", "2"], "coverage frame strides to time")
_CONFIG = config_flags.DEFINE_config_file("config", "configs/autolabel.py", "auto-label model config",
                                          lock_config=False)
_ENCODER_CONFIG = config_flags.DEFINE_config_file("encoder_config", "configs/autolabel.py:encoder",
                                                  "core-set encoder config", lock_config=False)


def main(argv):
    del argv
    import jax
    import numpy as np
    from sage_jax.data.dataset import Dataset
    from sage_jax.data.synthetic import make_synthetic_dataset
    from sage_jax.labeling import coreset
    from sage_jax.labeling.apply import online_probs
    from sage_jax.labeling.features import episode_frame_features
    from sage_jax.labeling.model_io import init_from_config

    if _DATASET.value:
        ds = Dataset.open(_DATASET.value)
    else:
        tmp = tempfile.mkdtemp(prefix="bench_labeling_")
        ds = make_synthetic_dataset(Path(tmp) / "synthetic", episodes=_EPISODES.value, image_size=96)
    out = {"dataset": str(ds.root), "episodes": len(ds), "frames": int(sum(ds.lengths)),
           "mean_length": float(np.mean(ds.lengths)), "device": str(jax.devices()[0]),
           "backend": jax.default_backend(), "cpu_count": __import__("os").cpu_count(),
           "machine": platform.machine()}

    enc_cfg = _ENCODER_CONFIG.value
    encoder = init_from_config(enc_cfg, ds)
    t0 = time.perf_counter()
    feats = episode_frame_features(encoder, ds)
    out["feature_seconds"] = time.perf_counter() - t0
    out["feature_frames_per_s"] = out["frames"] / out["feature_seconds"]
    out["feature_dim"] = int(feats[0].shape[1])
    out["encoder_vision_widths"] = list(enc_cfg.model.vision.widths)
    print(f"features: {out['feature_frames_per_s']:.0f} frames/s, dim {out['feature_dim']}", flush=True)
    out["coreset"] = {}
    for stride in (int(s) for s in _STRIDES.value):
        t0 = time.perf_counter()
        coreset.coverage_matrix(feats, frame_stride=stride)  # compile + run
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        delta = coreset.coverage_matrix(feats, frame_stride=stride)
        t1 = time.perf_counter()
        chosen = coreset.greedy_core_set(delta, _BUDGET.value, seed=0)
        t2 = time.perf_counter()
        out["coreset"][f"stride{stride}"] = {
            "coverage_seconds": t1 - t0, "greedy_seconds": t2 - t1, "selection_seconds": t2 - t0,
            "first_call_seconds_with_compile": first, "budget": _BUDGET.value, "selected": chosen,
            "psi": coreset.core_set_radius(delta, chosen)}
        print(f"core-set stride {stride}: {t2 - t0:.2f} s (Δ {t1 - t0:.2f} s, greedy {t2 - t1:.3f} s)", flush=True)

    if _RANDOM_DIM.value:
        rng = np.random.default_rng(0)
        rand = [rng.normal(size=(n, _RANDOM_DIM.value)).astype(np.float32) for n in ds.lengths]
        for stride in (int(s) for s in _STRIDES.value):
            coreset.coverage_matrix(rand, frame_stride=stride)
            t0 = time.perf_counter()
            delta = coreset.coverage_matrix(rand, frame_stride=stride)
            t1 = time.perf_counter()
            coreset.greedy_core_set(delta, _BUDGET.value, seed=0)
            t2 = time.perf_counter()
            out["coreset"][f"random_dim{_RANDOM_DIM.value}_stride{stride}"] = {
                "coverage_seconds": t1 - t0, "greedy_seconds": t2 - t1, "selection_seconds": t2 - t0}
            print(f"core-set random dim {_RANDOM_DIM.value} stride {stride}: {t2 - t0:.2f} s", flush=True)

    cfg = _CONFIG.value
    loaded = init_from_config(cfg, ds)
    episodes = list(range(min(len(ds), _APPLY_EPISODES.value)))
    timings: dict = {}
    for _ in online_probs(loaded, ds, episodes, batch_episodes=_BATCH.value, timings=timings):
        pass
    warm: dict = {}
    for _ in online_probs(loaded, ds, episodes, batch_episodes=_BATCH.value, timings=warm):
        pass  # second pass: every shape already compiled
    out["apply"] = {"episodes": len(episodes), "frames": warm["frames"], "batch_episodes": _BATCH.value,
                    "frames_per_s": warm["frames"] / warm["seconds"],
                    "first_pass_frames_per_s_with_compile": timings["frames"] / timings["seconds"],
                    "crop": int(cfg.data.crop), "vision_widths": list(cfg.model.vision.widths)}
    print(f"apply: {out['apply']['frames_per_s']:.0f} frames/s", flush=True)
    Path(_OUT.value).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps({k: v for k, v in out.items()}, indent=1))


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    app.run(main)
