"""Lay out the results of launch/paper_table.sh like the paper's tables (Markdown on stdout).

    python launch/paper_table.py results/paper [--keep_notes RESULTS.md] > RESULTS.md.new

With --keep_notes, everything of that file from the NOTES_MARK line on (the readings written by hand) is
appended after the tables, so regenerating the tables does not lose them. Its tables are kept too where OUT
holds nothing to replace them: a table whose results are missing from OUT (say, OUT holds one task's rerun
only), and the demonstrations and training-time rows of datasets and runs OUT does not hold.
"""

import json
import sys
from pathlib import Path

# (eval directory tag, row label); sage_w0 is the same SAGE checkpoint sampled with guidance off, sage_ens
# SAGE's run with its trainings of other seeds as one seed ensemble (paper_table.sh's ENSEMBLE_SEEDS), and
# sage_ens_w0 that ensemble sampled with guidance off
METHODS = (("sage", "SAGE"), ("sage_w0", "SAGE, w = 0 (no guidance)"), ("sage_ens", "SAGE, seed ensemble"),
           ("sage_ens_w0", "SAGE, seed ensemble, w = 0 (no guidance)"), ("dp", "Diffusion Policy"))
PAPER_DP_LAST = {"sort_blocks": 0.25, "push_buttons": 0.40, "wipe_dish": 0.35}
TASKS = ("push_buttons", "sort_blocks", "wipe_dish")  # the order of the tables
NOTES_MARK = "<!-- readings below: kept by launch/paper_table.py when the tables are regenerated -->"


def load(path):
    p = Path(path) / "results.json"
    return json.loads(p.read_text()) if p.exists() else None


def row_label(label: str, result: dict | None) -> str:
    """SAGE rows name the guidance scale their trials were sampled with (results.json's ``sampling``), and
    an ensemble's its members and how they were combined (results.json's ``ensemble``)."""
    w = ((result or {}).get("sampling") or {}).get("guidance_scale")
    if not label.startswith("SAGE") or w is None:
        return label
    unguided = " (no guidance)" if float(w) == 0 else ""
    ensemble = (result or {}).get("ensemble")
    if ensemble:
        return f"SAGE, w = {float(w):g}, {len(ensemble['members'])}-seed ensemble ({ensemble.get('combine')}){unguided}"
    return f"SAGE, w = {float(w):g}{unguided}"


def old_method_rows(old: dict, heading: str) -> dict[str, str]:
    """The rows of a previous file's table by METHODS tag (its "not run" rows left out)."""
    rows = {}
    for row in old.get(heading, []):
        if row.startswith("| ") and not row.rstrip().endswith("not run |") and row_method(row.split("|")[1].strip()):
            rows[row_method(row.split("|")[1].strip())] = row
    return rows


def row_method(label: str) -> str | None:
    """The METHODS tag a table row's label belongs to (None: not a method's row)."""
    if label.startswith("SAGE"):
        unguided = "(no guidance)" in label
        if "ensemble" in label:
            return "sage_ens_w0" if unguided else "sage_ens"
        return "sage_w0" if unguided else "sage"
    return "dp" if label.startswith("Diffusion Policy") else None


def kept_notes(path) -> list[str]:
    """The lines of ``path`` from NOTES_MARK on ([] if the file or the mark is missing)."""
    p = Path(path)
    if not p.exists():
        return []
    lines = p.read_text().splitlines()
    return lines[lines.index(NOTES_MARK):] if NOTES_MARK in lines else []


def old_sections(path) -> dict[str, list[str]]:
    """The tables part of an earlier RESULTS.md (before NOTES_MARK): each "## heading" with its lines."""
    p = Path(path) if path else None
    if p is None or not p.exists():
        return {}
    lines = p.read_text().splitlines()
    lines = lines[:lines.index(NOTES_MARK)] if NOTES_MARK in lines else lines
    sections, name = {}, None
    for line in lines:
        if line.startswith("## "):
            name = line[3:].strip()
            sections[name] = []
        elif name is not None:
            sections[name].append(line)
    return sections


def kept_rows(old: list[str], first_cells: set[str]) -> list[str]:
    """Rows of an old table whose first cell is in ``first_cells``."""
    return [line for line in old if line.startswith("| ") and line.split("|")[1].strip() in first_cells]


def kept_table(old: dict, heading: str) -> list[str]:
    """An old section, marked as kept ([] if the old file has none)."""
    if heading not in old:
        return []
    note = "Kept from the previous RESULTS.md: the results folder holds no results for this table."
    body = [line for line in old[heading] if line != note]  # kept once more: marked once
    while body and not body[-1].strip():
        body = body[:-1]
    return [f"## {heading}", *body, "", note, ""]


def demonstrations(out, old: dict | None = None) -> list[str]:
    """A table of each task's collected dataset: what it was recorded on, its size, and the collection flags
    (from the dataset's manifest.json; [] when no dataset was collected yet)."""
    rows = []
    for task in TASKS:
        p = Path(out) / "data" / task / "manifest.json"
        if not p.exists():
            rows += kept_rows((old or {}).get("Demonstrations", []), {task})
            continue
        m = json.loads(p.read_text())
        meta = m.get("metadata") or {}
        source = m.get("task", task) + (f":{meta['variant']}" if meta.get("variant") else "")
        if meta.get("placements"):
            source += f" (ends after {int(meta['placements'])} placements)"
        eps = m.get("episodes") or []
        frames = sum(int(e.get("length", 0)) for e in eps)
        rows.append(f"| {task} | {source} | {len(eps)} | {frames:,} | {float(meta.get('perturb', 0)):g} "
                    f"| {float(meta.get('near_miss', 0)):g} | {float(meta.get('detour', 0)):g} |")
    if not rows:
        return []
    return ["## Demonstrations", "", "Scripted expert (`sage_jax.collect`); perturb: the scale in metres of the "
            "DART-style disturbances, near_miss: the probability per press, grasp or dip of a missed attempt "
            "that is retried, detour: the probability per sort_blocks approach that the arm first hovers over a "
            "block of the other colour (the recorded actions go to the right one).", "",
            "| task | recorded on | episodes | frames | perturb | near_miss | detour |",
            "|---|---|---|---|---|---|---|", *rows, ""]


def shown_when_missing(label: str) -> bool:
    """Rows shown as "not run" when their results are missing (the w = 0 ablation row and the seed ensemble's
    are left out instead)."""
    return "w = 0" not in label and "ensemble" not in label


KEPT_ROWS_NOTE = "Rows kept from the previous RESULTS.md (the results folder holds none for them): "


def main(out, keep_notes=None):
    out = Path(out)
    old = old_sections(keep_notes)
    missing = []
    lines = ["# Simulation results (launch/paper_table.sh)", "",
             "Per-stage cumulative success: the share of trials that completed stages 1..i in order "
             "(20 trials per cell unless noted).", ""]
    lines += demonstrations(out, old)
    for task in TASKS:
        for variant in ("standard", "distracting"):
            heading = f"{task} ({variant})"
            results = [(m, label, load(out / "eval" / f"{task}_{m}_{variant}")) for m, label in METHODS]
            if not any(r for _, _, r in results):
                kept = kept_table(old, heading)
                if not kept:
                    missing.append(heading)
                lines += kept
                continue
            # a method OUT holds no results for keeps its row of the previous file's table, if it had one
            old_rows = old_method_rows(old, heading)
            rows = [(old_rows[m] if r is None and m in old_rows else row_label(label, r), r)
                    for m, label, r in results if r is not None or m in old_rows or shown_when_missing(label)]
            names = next(r for _, _, r in results if r)["stage_names"]
            lines += [f"## {heading}", "", "| method | " + " | ".join(names) + " | trials |",
                      "|---|" + "---|" * (len(names) + 1)]
            kept_labels = []
            for label, r in rows:
                if label.startswith("| "):  # a kept row
                    lines.append(label)
                    kept_labels.append(label.split("|")[1].strip())
                elif r is None:
                    lines.append(f"| {label} | " + " | ".join("—" for _ in names) + " | not run |")
                else:
                    cs = r["cumulative_success"]
                    vals = [cs[n] if isinstance(cs, dict) else cs[i] for i, n in enumerate(names)]
                    lines.append(f"| {label} | " + " | ".join(f"{float(v):.2f}" for v in vals) + f" | {r['trials']} |")
            if variant == "standard":
                lines.append(f"\nPaper's Diffusion Policy at the last stage: {PAPER_DP_LAST[task]:.2f}.")
            if kept_labels:
                lines.append("\n" + KEPT_ROWS_NOTE + ", ".join(kept_labels) + ".")
            lines.append("")
    results = [(m, label, load(out / "eval" / f"sort_blocks_{m}_endless")) for m, label in METHODS]
    endless_heading = "sort_blocks endless (consecutive correct grasps, goal 50)"
    if any(r for _, _, r in results):
        old_rows = old_method_rows(old, endless_heading)
        lines += [f"## {endless_heading}", "", "| method | per trial | mean |", "|---|---|---|"]
        kept_labels = []
        for m, label, r in results:
            if r:
                lines.append(f"| {row_label(label, r)} | {r['endless']['correct_grasps']} | {r['endless']['mean']:.1f} |")
            elif m in old_rows:
                lines.append(old_rows[m])
                kept_labels.append(old_rows[m].split("|")[1].strip())
        if kept_labels:
            lines.append("\n" + KEPT_ROWS_NOTE + ", ".join(kept_labels) + ".")
        lines.append("")
    else:
        lines += kept_table(old, endless_heading)
    lines += ["## Training time", "", "| run | steps | minutes (last sitting) | steps/s (median of the log) |",
              "|---|---|---|---|"]
    runs = sorted((out / "runs").glob("*/TRAIN_SECONDS_LAST_SITTING"))
    rows = {}
    for p in runs:
        steps, rate = "?", "?"
        metrics = p.parent / "metrics.jsonl"
        if metrics.exists():
            recs = [json.loads(x) for x in metrics.read_text().splitlines() if x.strip()]
            rates = sorted(r["steps_per_s"] for r in recs
                           if isinstance(r.get("steps_per_s"), (int, float)) and r["steps_per_s"] > 0)
            steps = max((int(r.get("step", 0)) for r in recs), default="?")
            rate = f"{rates[len(rates) // 2]:.2f} (fastest {rates[-1]:.2f})" if rates else "?"
        rows[p.parent.name] = f"| {p.parent.name} | {steps} | {int(p.read_text().strip()) / 60:.1f} | {rate} |"
    # the rows of runs OUT does not hold stay as the earlier file had them
    runs_named = {f"{t}_{m}" for t in TASKS for m, _ in METHODS}
    for row in [r for r in old.get("Training time", []) if r.startswith("| ")
                and r.split("|")[1].strip().split("_seed")[0] in runs_named]:  # the ensembles' runs too
        rows.setdefault(row.split("|")[1].strip(), row)
    lines += [rows[name] for name in sorted(rows)]
    if missing:
        lines += ["", "Not run yet (rerun `bash launch/paper_table.sh`; it continues where it stopped): "
                  + ", ".join(missing) + "."]
    notes = kept_notes(keep_notes) if keep_notes else []
    if notes:
        lines += [""] + notes
    print("\n".join(lines))


if __name__ == "__main__":
    args = sys.argv[1:]
    keep = None
    if "--keep_notes" in args:
        i = args.index("--keep_notes")
        if i + 1 >= len(args):
            sys.exit("--keep_notes needs a file (e.g. RESULTS.md)")
        keep = args[i + 1]
        del args[i:i + 2]
    main(args[0] if args else "results/paper", keep)
