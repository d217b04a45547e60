"""The labeling ablation (SAGE): active vs random selection × soft vs hard labels over budgets b,
and the soft-label δ sweep at one budget. Resumable: each finished cell leaves result.json and is
skipped on a rerun; unfinished training resumes from its checkpoint.

    python launch/ablation_labeling.py --dataset data/sort_blocks --out runs/ablation_labeling \
        --config configs/autolabel.py --encoder_config configs/autolabel.py:encoder

A person labeling is played by an oracle: the selected episodes' ground-truth boundaries are
written to a boundary file and imported with `label import`, exactly as a scripted user would.
The oracle is exact by default; `--annotator_noise_s S` makes it misplace each boundary by a
Gaussian S seconds, as a person does (soft labels exist for that imprecision: with exact marks
and exact ground truth, hard labels have nothing to be soft about).
Each cell works in its own workspace (`label fork`: frames shared by symlink, the source's
labels kept aside as ground truth), so cells never see each other's labels.

Outputs under --out: cells/<cell>/result.json, results.json (all cells + tables), ablation.png.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path

from absl import app, flags, logging
from ml_collections import config_flags

_DATASET = flags.DEFINE_string("dataset", None, "source dataset with ground-truth (sim) labels")
_OUT = flags.DEFINE_string("out", None, "results directory")
_BUDGETS = flags.DEFINE_list("budgets", ["2", "5", "10", "20", "40"], "labeling budgets b")
_DELTAS = flags.DEFINE_list("deltas", ["0", "0.1", "0.3", "1", "1.7", "2.3"], "δ sweep values in seconds")
_SWEEP_BUDGET = flags.DEFINE_integer("sweep_budget", 20, "budget of the δ sweep")
_SOFT_DELTA = flags.DEFINE_float("soft_delta", 1.0, "δ (seconds) of the 'soft' cells")
_SEED = flags.DEFINE_integer("seed", 0, "selection seed (random cells, tie-breaks)")
_FRAME_STRIDE = flags.DEFINE_integer("frame_stride", 1, "core-set coverage frame stride (1 = every frame)")
_SWITCH = flags.DEFINE_float("switch_prob", 0.05, "smoothing prior's per-frame advance probability")
_CONFIG = config_flags.DEFINE_config_file("config", "configs/autolabel.py", "auto-label model config",
                                          lock_config=False)
_ENCODER_CONFIG = config_flags.DEFINE_config_file("encoder_config", "configs/autolabel.py:encoder",
                                                  "core-set encoder config", lock_config=False)
_NOISE = flags.DEFINE_float("annotator_noise_s", 0.0, "std (seconds) of the oracle annotator's boundary "
                            "placement; 0 = exact ground-truth boundaries. A different value needs its own --out")
_ONLY = flags.DEFINE_list("only", [], "run only these cell names (default: all)")


def _write_json(path: Path, obj) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=float) + "\n")
    os.replace(tmp, path)


def cells(budgets, deltas, sweep_budget, soft_delta):
    """(name, selection, δ seconds, budget), deduplicated: grid cells first, then the δ sweep."""
    out, seen = [], set()

    def add(sel, delta, b):
        key = (sel, float(delta), int(b))
        if key not in seen:
            seen.add(key)
            out.append((f"{sel}_d{float(delta):g}_b{int(b)}", sel, float(delta), int(b)))

    for b in budgets:
        for sel in ("active", "random"):
            for delta in (soft_delta, 0.0):
                add(sel, delta, b)
    for delta in deltas:
        add("active", delta, sweep_budget)
    return out


def select_cells(grid_cells, only):
    """The cells to run: all of the grid, or those named in ``only`` in the order given (so a long sweep
    can run its most wanted cells first). A name outside the grid is an error that lists the grid."""
    if not only:
        return list(grid_cells)
    by_name = {c[0]: c for c in grid_cells}
    unknown = [n for n in only if n not in by_name]
    if unknown:
        raise app.UsageError(f"--only: unknown cells {unknown}; this grid has {sorted(by_name)}")
    return [by_name[n] for n in only]


def finished_results(out: Path, grid_cells) -> list:
    """Every finished cell of the grid under ``out``, also those finished by earlier (--only) runs."""
    paths = (out / "cells" / c[0] / "result.json" for c in grid_cells)
    return [json.loads(p.read_text()) for p in paths if p.exists()]


def encoder_coverage(dataset_path, out: Path, encoder_config, frame_stride: int):
    """Train (or reuse) the diffusion-only encoder once and cache Δ for every cell."""
    import numpy as np
    from sage_jax.data.dataset import Dataset
    from sage_jax.labeling import autolabel, coreset
    from sage_jax.labeling.features import episode_frame_features
    from sage_jax.labeling.model_io import load_model
    path = out / f"coverage_stride{frame_stride}.npy"
    if path.exists():
        return np.load(path)
    autolabel.train_encoder(dataset_path, out / "encoder", encoder_config)
    ds = Dataset.open(dataset_path)
    t0 = time.perf_counter()
    feats = episode_frame_features(load_model(out / "encoder"), ds)
    t1 = time.perf_counter()
    delta = coreset.coverage_matrix(feats, frame_stride=frame_stride)
    t2 = time.perf_counter()
    _write_json(out / "coverage_timing.json", {"episodes": len(ds), "frames": int(sum(ds.lengths)),
                                               "feature_seconds": t1 - t0, "coverage_seconds": t2 - t1,
                                               "frame_stride": frame_stride})
    np.save(path, delta)
    return delta


def run_cell(name, sel, delta_s, budget, *, source, out: Path, config, coverage, seed, switch_prob,
             annotator_noise_s: float = 0.0) -> dict:
    from sage_jax.data.dataset import Dataset
    from sage_jax.labeling import autolabel, coreset
    from sage_jax.labeling.apply import apply_labels
    from sage_jax.labeling.boundaries import import_boundaries
    from sage_jax.labeling.model_io import load_model
    from sage_jax.labeling.report import report, smoothing_comparison
    from sage_jax.labeling.workspace import fork, ground_truth_boundaries, manual_episodes, write_selection
    cell = out / "cells" / name
    result_path = cell / "result.json"
    if result_path.exists():
        done = json.loads(result_path.read_text())
        if float(done.get("annotator_noise_s", 0.0)) != float(annotator_noise_s):
            raise app.UsageError(f"{result_path}: this cell was labeled with annotator noise "
                                 f"{done.get('annotator_noise_s', 0.0)} s, not --annotator_noise_s="
                                 f"{annotator_noise_s}; give the new value its own --out")
        record = cell / "autolabel" / "labeled_episodes.json"
        if "self_check" not in done and record.exists() and (cell / "workspace" / "manifest.json").exists():
            # a cell finished before the self-check existed: run it once on its model and keep it
            from sage_jax.labeling.self_check import recorded_summary
            done["self_check"] = recorded_summary(cell / "autolabel", cell / "workspace",
                                                  json.loads(record.read_text()), log=logging.warning)
            _write_json(result_path, done)
        logging.info("cell %s: done, skipped", name)
        return done
    t0 = time.time()
    source_ds = Dataset.open(source)
    n_episodes = len(source_ds)
    if sel == "active":
        chosen = coreset.greedy_core_set(coverage, budget, seed=seed)
    else:
        chosen = coreset.random_selection(n_episodes, budget, seed=seed)
    # Resume only a cell begun with the same selection; otherwise (other seed, stride, encoder) start it over.
    record = cell / "selection.json"
    old_ws = cell / "workspace"
    stale = record.exists() and json.loads(record.read_text()) != chosen
    if not stale and (old_ws / "manifest.json").exists():
        stale = manual_episodes(Dataset.open(old_ws)) != sorted(chosen)  # also a cell begun without the record
    if stale:
        logging.warning("cell %s: selection changed since it was started; starting it over", name)
        shutil.rmtree(cell)
    cell.mkdir(parents=True, exist_ok=True)
    _write_json(record, chosen)
    ws = fork(source, cell / "workspace", exist_ok=True)
    write_selection(ws, chosen, {"method": sel, "budget": budget, "seed": seed})
    boundary_file = cell / "boundaries.json"
    noise_frames = annotator_noise_s * float(source_ds.fps)
    _write_json(boundary_file, ground_truth_boundaries(ws, chosen, noise_frames=noise_frames, seed=seed))  # the oracle
    import_boundaries(ws, boundary_file)
    c = config.copy_and_resolve_references()
    c.data.soft_label_delta_s = float(delta_s)
    trained = autolabel.train_autolabel(ws.root, cell / "autolabel", c)
    loaded = load_model(cell / "autolabel")
    applied = apply_labels(loaded, ws)
    rep = report(ws, cell / "report", timelines=True)
    smooth = smoothing_comparison(ws, applied.written, switch_prob=switch_prob,
                                  initial_stage=loaded.sampling.initial_stage)
    result = {"cell": name, "selection": sel, "delta_s": delta_s, "budget": budget, "selected": chosen,
              "annotator_noise_s": float(annotator_noise_s),
              "mislabeled_episodes": rep["mislabeled_episodes"], "mean_accuracy": rep["mean_accuracy"],
              "auto_mean_accuracy": rep["auto_mean_accuracy"], "episodes": rep["episodes_with_ground_truth"],
              "apply": applied.to_json(), "smoothing": smooth, "self_check": trained.get("self_check"),
              "seconds": time.time() - t0}
    _write_json(result_path, result)
    logging.info("cell %s: %d mislabeled, mean accuracy %.4f", name, result["mislabeled_episodes"],
                 result["mean_accuracy"])
    return result


def tables(results, budgets, deltas, sweep_budget, soft_delta) -> dict:
    by = {(r["selection"], float(r["delta_s"]), int(r["budget"])): r for r in results}
    grid = {}
    for sel in ("active", "random"):
        for label, d in (("soft", soft_delta), ("hard", 0.0)):
            row = [by.get((sel, d, b)) for b in budgets]
            grid[f"{sel}+{label}"] = {
                "mislabeled_episodes": [r["mislabeled_episodes"] if r else None for r in row],
                "mean_accuracy": [r["mean_accuracy"] if r else None for r in row]}
    sweep_rows = [by.get(("active", d, sweep_budget)) for d in deltas]
    sweep = {"delta_s": list(deltas), "budget": sweep_budget,
             "mislabeled_episodes": [r["mislabeled_episodes"] if r else None for r in sweep_rows],
             "mean_accuracy": [r["mean_accuracy"] if r else None for r in sweep_rows]}
    # offline smoothing vs the online recurrence, auto-labeled episodes only (see labeling/smoothing.py)
    smoothing = {r["cell"]: {k: v["mean_accuracy"] for k, v in r.get("smoothing", {}).items()}
                 for r in results if "cell" in r}
    checks = {r["cell"]: {**r["self_check"], "mislabeled_episodes": r["mislabeled_episodes"],
                          "outcome_accuracy": r["mean_accuracy"]}
              for r in results if r.get("self_check") and "cell" in r}
    return {"budgets": list(budgets), "grid": grid, "delta_sweep": sweep, "smoothing_auto_accuracy": smoothing,
            "self_check": checks}


def figure(tab, path: Path) -> None:
    from sage_jax.labeling.plots import line_panel, side_by_side
    grid = tab["grid"]
    mis = {k: v["mislabeled_episodes"] for k, v in grid.items()}
    acc = {k: [None if a is None else 100 * a for a in v["mean_accuracy"]] for k, v in grid.items()}
    all_mis = [m for v in mis.values() for m in v if m is not None] + [1]
    all_acc = [a for v in acc.values() for a in v if a is not None] or [100.0]
    sw = tab["delta_sweep"]
    sw_acc = [None if a is None else 100 * a for a in sw["mean_accuracy"]]
    lo = min(all_acc + [a for a in sw_acc if a is not None])
    panels = [
        line_panel("mislabeled episodes (acc < 90%) vs budget b", tab["budgets"], mis, y_min=0,
                   y_max=4 * -(-max(all_mis) // 4)),  # a multiple of 4: integer ticks
        line_panel("mean frame accuracy (%) vs budget b", tab["budgets"], acc, y_min=max(0.0, lo - 2), y_max=100,
                   y_fmt="{:.1f}"),
        line_panel(f"active + soft, b={sw['budget']}: accuracy (%) vs delta (s)", sw["delta_s"],
                   {"mean accuracy": sw_acc}, y_min=max(0.0, lo - 2), y_max=100, y_fmt="{:.1f}"),
    ]
    side_by_side(panels).save(path)


def markdown(tab) -> str:
    lines = ["| selection + labels | " + " | ".join(f"b={b}" for b in tab["budgets"]) + " |",
             "|---|" + "---|" * len(tab["budgets"])]
    for name, v in tab["grid"].items():
        cells_ = [("-" if m is None else f"{m} / {100 * a:.2f}%") for m, a in zip(v["mislabeled_episodes"],
                                                                                 v["mean_accuracy"])]
        lines.append(f"| {name} | " + " | ".join(cells_) + " |")
    sw = tab["delta_sweep"]
    lines += ["", f"δ sweep (active + soft, b={sw['budget']}): mislabeled / mean accuracy", "",
              "| δ (s) | " + " | ".join(str(d) for d in sw["delta_s"]) + " |", "|---|" + "---|" * len(sw["delta_s"]),
              "| | " + " | ".join("-" if m is None else f"{m} / {100 * a:.2f}%"
                                  for m, a in zip(sw["mislabeled_episodes"], sw["mean_accuracy"])) + " |"]
    checks = tab.get("self_check", {})
    if checks:
        lines += ["", "self-check (the model run free over its own labeled episodes, labeling/self_check.py) "
                  "against the cell's outcome", "",
                  "| cell | labeled episodes below 90% | their mean accuracy | mislabeled | mean accuracy |",
                  "|---|---|---|---|---|"]
        for cell, v in checks.items():
            lines.append(f"| {cell} | {len(v['below_threshold'])} / {v['episodes']} | {100 * v['mean_accuracy']:.2f}% "
                         f"| {v['mislabeled_episodes']} | {100 * v['outcome_accuracy']:.2f}% |")
    sm = tab.get("smoothing_auto_accuracy", {})
    methods = sorted({k for v in sm.values() for k in v}, key=lambda k: (k != "online", k))
    if methods:
        lines += ["", "mean accuracy of the auto-labeled episodes: online recurrence vs offline smoothing", "",
                  "| cell | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
        for cell, v in sm.items():
            lines.append(f"| {cell} | " + " | ".join("-" if v.get(m) is None else f"{100 * v[m]:.2f}%"
                                                     for m in methods) + " |")
    return "\n".join(lines)


def main(argv):
    del argv
    if not _DATASET.value or not _OUT.value:
        raise app.UsageError("--dataset and --out are required")
    import jax
    out = Path(_OUT.value)
    out.mkdir(parents=True, exist_ok=True)
    # Every cell compiles the same programs: a persistent cache makes cells after the first cheap.
    jax.config.update("jax_compilation_cache_dir", str(out / "jax_cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    from sage_jax.data.dataset import Dataset
    source = Path(_DATASET.value)
    ds = Dataset.open(source)
    missing = [eid for i, eid in enumerate(ds.episode_ids) if ds.read_labels(i) is None]
    if missing:  # the source's labels become each workspace's ground truth (`label fork`)
        raise app.UsageError(f"{source}: {len(missing)} episodes have no ground-truth labels "
                             f"(first {missing[0]}); the ablation needs a simulator dataset")
    budgets = [int(b) for b in _BUDGETS.value]
    deltas = [float(d) for d in _DELTAS.value]
    too_big = [b for b in budgets + [_SWEEP_BUDGET.value] if not 1 <= b < len(ds)]
    if too_big:
        raise app.UsageError(f"budgets {too_big} do not fit {len(ds)} episodes (need 1 <= b < {len(ds)})")
    grid_cells = cells(budgets, deltas, _SWEEP_BUDGET.value, _SOFT_DELTA.value)
    todo = select_cells(grid_cells, _ONLY.value)
    coverage = None
    if any(sel == "active" for _, sel, _, _ in todo):
        coverage = encoder_coverage(source, out, _ENCODER_CONFIG.value, _FRAME_STRIDE.value)
    for n, (name, sel, delta_s, budget) in enumerate(todo):
        logging.info("cell %d/%d: %s", n + 1, len(todo), name)
        run_cell(name, sel, delta_s, budget, source=source, out=out, config=_CONFIG.value,
                 coverage=coverage, seed=_SEED.value, switch_prob=_SWITCH.value, annotator_noise_s=_NOISE.value)
    results = finished_results(out, grid_cells)
    logging.info("%d of %d cells of the grid finished", len(results), len(grid_cells))
    tab = tables(results, budgets, deltas, _SWEEP_BUDGET.value, _SOFT_DELTA.value)
    _write_json(out / "results.json", {"dataset": str(source), "episodes": len(ds), "soft_delta_s":
                                       _SOFT_DELTA.value, "annotator_noise_s": _NOISE.value, "tables": tab,
                                       "cells": results})
    figure(tab, out / "ablation.png")
    table = markdown(tab)
    (out / "results.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    app.run(main)
