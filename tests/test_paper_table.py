"""launch/paper_table.py: the paper's tables from evaluation results, keeping the hand-written readings."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "launch"))

import paper_table  # noqa: E402


def _result(path: Path, success, w=None):
    path.mkdir(parents=True)
    path.joinpath("results.json").write_text(json.dumps({
        "trials": 20, "stage_names": ["press_yellow", "press_pink", "press_blue"], "cumulative_success": success,
        **({"sampling": {"guidance_scale": w}} if w is not None else {})}))


def test_tables_and_kept_notes(tmp_path):
    out = tmp_path / "paper"
    _result(out / "eval" / "push_buttons_sage_standard", [1.0, 0.95, 0.9], w=1.5)
    _result(out / "eval" / "push_buttons_sage_w0_standard", [0.9, 0.8, 0.7], w=0.0)
    _result(out / "eval" / "push_buttons_dp_standard", [0.7, 0.25, 0.15])
    _result(out / "eval" / "wipe_dish_dp_standard", [0.7, 0.25, 0.15])
    data = out / "data" / "push_buttons"
    data.mkdir(parents=True)
    data.joinpath("manifest.json").write_text(json.dumps({
        "task": "push_buttons", "metadata": {"variant": "clutter", "perturb": 0.03, "near_miss": 0.1},
        "episodes": [{"id": "episode_000000", "length": 1200}, {"id": "episode_000001", "length": 34}]}))
    data = out / "data" / "sort_blocks"
    data.mkdir(parents=True)
    data.joinpath("manifest.json").write_text(json.dumps({
        "task": "sort_blocks", "metadata": {"variant": "endless", "placements": 6, "detour": 0.4},
        "episodes": [{"id": "episode_000000", "length": 563}]}))
    old = tmp_path / "RESULTS.md"
    old.write_text("# old tables\n\n| stale | 0.00 |\n\n" + paper_table.NOTES_MARK + "\n\n## Reading\n\nkept text\n")
    p = subprocess.run([sys.executable, str(ROOT / "launch" / "paper_table.py"), str(out), "--keep_notes", str(old)],
                       capture_output=True, text=True, check=True)
    text = p.stdout
    assert "| SAGE, w = 1.5 | 1.00 | 0.95 | 0.90 | 20 |" in text  # the row names the scale it was sampled with
    assert "| SAGE, w = 0 (no guidance) | 0.90 | 0.80 | 0.70 | 20 |" in text
    wipe = text.split("## wipe_dish (standard)")[1].split("##")[0]
    assert "| SAGE | — | — | — | not run |" in wipe and "w = 0" not in wipe  # a missing ablation row is left out
    assert "| Diffusion Policy | 0.70 | 0.25 | 0.15 | 20 |" in text
    # the collected datasets are described from their manifests; tasks without one are left out
    assert "| push_buttons | push_buttons:clutter | 2 | 1,234 | 0.03 | 0.1 | 0 |" in text
    assert "| sort_blocks | sort_blocks:endless (ends after 6 placements) | 1 | 563 | 0 | 0 | 0.4 |" in text
    assert "| wipe_dish | " not in text.split("## Demonstrations")[1].split("##")[0]
    assert "push_buttons (distracting)" not in text.split("Not run yet")[0]  # no results, no table
    assert "sort_blocks (standard)" in text.split("Not run yet")[1]
    assert "stale" not in text  # the old tables are replaced
    assert text.rstrip().endswith("kept text") and paper_table.NOTES_MARK in text
    # without the mark nothing is kept; without --keep_notes neither
    old.write_text("# no mark\nkept text\n")
    assert paper_table.kept_notes(old) == []
    assert paper_table.kept_notes(tmp_path / "missing.md") == []


def test_a_rerun_of_one_task_keeps_the_other_tasks_tables(tmp_path):
    # the full results: push_buttons and wipe_dish tables, their datasets and runs
    full = tmp_path / "full"
    _result(full / "eval" / "push_buttons_sage_standard", [1.0, 0.95, 0.9], w=1.0)
    _result(full / "eval" / "wipe_dish_sage_standard", [0.9, 0.8, 0.6], w=1.0)
    for task in ("push_buttons", "wipe_dish"):
        (full / "data" / task).mkdir(parents=True)
        (full / "data" / task / "manifest.json").write_text(json.dumps({
            "task": task, "metadata": {}, "episodes": [{"id": "episode_000000", "length": 10}]}))
        run = full / "runs" / f"{task}_sage"
        run.mkdir(parents=True)
        (run / "TRAIN_SECONDS_LAST_SITTING").write_text("600")
    results = tmp_path / "RESULTS.md"
    results.write_text(paper_table_text(full, None) + "\n" + paper_table.NOTES_MARK + "\n\nkept text\n")
    # a later OUT holds a push_buttons rerun only
    part = tmp_path / "part"
    _result(part / "eval" / "push_buttons_sage_standard", [0.5, 0.4, 0.3], w=1.0)
    (part / "runs" / "push_buttons_sage").mkdir(parents=True)
    (part / "runs" / "push_buttons_sage" / "TRAIN_SECONDS_LAST_SITTING").write_text("1200")
    text = paper_table_text(part, results)
    assert "| SAGE, w = 1 | 0.50 | 0.40 | 0.30 | 20 |" in text and "| 1.00 | 0.95 | 0.90 |" not in text
    wipe = text.split("## wipe_dish (standard)")[1].split("\n## ")[0]
    assert "| SAGE, w = 1 | 0.90 | 0.80 | 0.60 | 20 |" in wipe and "Kept from the previous RESULTS.md" in wipe
    assert "wipe_dish (standard)" not in text.split("Not run yet")[1]  # kept, not missing
    demos = text.split("## Demonstrations")[1].split("\n## ")[0]
    assert "| push_buttons | push_buttons | 1 | 10 |" in demos and "| wipe_dish | wipe_dish | 1 | 10 |" in demos
    timing = text.split("## Training time")[1].split("\n\n")[1]
    assert "| push_buttons_sage | ? | 20.0 | ? |" in timing and "| wipe_dish_sage | ? | 10.0 | ? |" in timing
    assert text.rstrip().endswith("kept text")
    # regenerating from the result keeps the same text: the kept tables are marked once
    results.write_text(text)
    assert paper_table_text(part, results) == text


def paper_table_text(out, keep):
    args = [sys.executable, str(ROOT / "launch" / "paper_table.py"), str(out)] + (["--keep_notes", str(keep)] if keep else [])
    return subprocess.run(args, capture_output=True, text=True, check=True).stdout


def test_paper_table_sh_writes_the_tables_where_RESULTS_says(tmp_path):
    # an experiment into its own OUT (here with no tasks to run) writes its tables to RESULTS and leaves the
    # project's RESULTS.md as it was, taking the tables and readings it holds no results for from it
    import os

    project = (ROOT / "RESULTS.md").read_bytes()
    target = tmp_path / "exp" / "RESULTS.md"
    env = {**os.environ, "TASKS": " ", "RESULTS": str(target)}
    run = lambda: subprocess.run(["bash", str(ROOT / "launch" / "paper_table.sh"), str(tmp_path / "exp")],  # noqa: E731
                                 env=env, capture_output=True, text=True)
    try:
        p = run()
        assert p.returncode == 0, p.stderr[-2000:]
        assert (ROOT / "RESULTS.md").read_bytes() == project
        text = target.read_text()
        assert f"wrote {target}" in p.stdout and paper_table.NOTES_MARK in text
        assert "Kept from the previous RESULTS.md" in text and not (tmp_path / "exp" / "RESULTS.md.new").exists()
        # a rerun keeps what the experiment's own file says
        target.write_text(text.replace(paper_table.NOTES_MARK, paper_table.NOTES_MARK + "\n\nexperiment's own note"))
        assert run().returncode == 0
        assert "experiment's own note" in target.read_text() and (ROOT / "RESULTS.md").read_bytes() == project
    finally:  # a regression must not leave the project's file rewritten
        (ROOT / "RESULTS.md").write_bytes(project)


def test_a_seed_ensemble_row_is_added_and_missing_rows_are_kept(tmp_path):
    """An OUT holding only the seed ensemble's sort_blocks results (paper_table.sh's ENSEMBLE_SEEDS) adds its
    rows to the previous file's tables, whose other rows are kept and said to be kept."""
    names = ["red_1", "blue_1", "red_2", "blue_2"]
    ensemble = {"members": ["r/sort_blocks_sage", "r/sort_blocks_sage_seed1", "r/sort_blocks_sage_seed2"],
                "combine": "medoid"}
    full = tmp_path / "full"
    for m, last in (("sage", 0.85), ("dp", 0.0)):
        p = full / "eval" / f"sort_blocks_{m}_distracting"
        p.mkdir(parents=True)
        p.joinpath("results.json").write_text(json.dumps({
            "trials": 20, "stage_names": names, "cumulative_success": [1.0, 1.0, 0.9, last],
            **({"sampling": {"guidance_scale": 1.0}} if m == "sage" else {})}))
    p = full / "eval" / "sort_blocks_sage_endless"
    p.mkdir(parents=True)
    p.joinpath("results.json").write_text(json.dumps({
        "trials": 3, "stage_names": names, "cumulative_success": [1.0] * 4, "sampling": {"guidance_scale": 1.0},
        "endless": {"correct_grasps": [50, 50, 50], "mean": 50.0}}))
    results = tmp_path / "RESULTS.md"
    results.write_text(paper_table_text(full, None) + "\n" + paper_table.NOTES_MARK + "\n")
    part = tmp_path / "part"
    for tag, w in (("sage_ens", 1.0), ("sage_ens_w0", 0.0)):  # the ensemble with its guidance, and without
        for variant, last in (("distracting", 0.95 - 0.05 * w), ("endless", None)):
            p = part / "eval" / f"sort_blocks_{tag}_{variant}"
            p.mkdir(parents=True)
            p.joinpath("results.json").write_text(json.dumps({
                "trials": 20 if last else 3, "stage_names": names,
                "cumulative_success": [1.0, 1.0, 1.0, last or 1.0], "sampling": {"guidance_scale": w},
                "ensemble": ensemble,
                **({} if last else {"endless": {"correct_grasps": [50, 49 - int(w), 50], "mean": 49.7 - w / 3}})}))
    text = paper_table_text(part, results)
    table = text.split("## sort_blocks (distracting)")[1].split("\n## ")[0]
    assert table.index("| SAGE, w = 1 | 1.00 | 1.00 | 0.90 | 0.85 | 20 |") < table.index(
        "| SAGE, w = 1, 3-seed ensemble (medoid) | 1.00 | 1.00 | 1.00 | 0.90 | 20 |") < table.index(
        "| SAGE, w = 0, 3-seed ensemble (medoid) (no guidance) | 1.00 | 1.00 | 1.00 | 0.95 | 20 |") < table.index(
        "| Diffusion Policy | 1.00 | 1.00 | 0.90 | 0.00 | 20 |")
    assert paper_table.KEPT_ROWS_NOTE + "SAGE, w = 1, Diffusion Policy." in table
    endless = text.split("## sort_blocks endless")[1].split("\n## ")[0]
    assert "| SAGE, w = 1 | [50, 50, 50] | 50.0 |" in endless
    assert "| SAGE, w = 1, 3-seed ensemble (medoid) | [50, 48, 50] | 49.4 |" in endless
    assert "| SAGE, w = 0, 3-seed ensemble (medoid) (no guidance) | [50, 49, 50] | 49.7 |" in endless
    results.write_text(text)  # regenerating keeps the same text: each kept row once, the note once
    assert paper_table_text(part, results) == text
