"""The labeling ablation driver: its cell grid, resumability and tables (the runs themselves are
exercised by `TINY=1 launch/ablation_labeling.sh`)."""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def driver():
    spec = importlib.util.spec_from_file_location("ablation_labeling", ROOT / "launch" / "ablation_labeling.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cells_cover_the_grid_and_the_sweep_once(driver):
    cells = driver.cells([2, 5, 10, 20, 40], [0, 0.1, 0.3, 1, 1.7, 2.3], 20, 1.0)
    names = [c[0] for c in cells]
    assert len(names) == len(set(names)) == 5 * 2 * 2 + 4  # δ = 0 and 1 at b = 20 are grid cells already
    assert ("active_d1_b20", "active", 1.0, 20) in cells and ("active_d2.3_b20", "active", 2.3, 20) in cells
    assert ("random_d0_b40", "random", 0.0, 40) in cells


def test_finished_cells_are_skipped(driver, tmp_path):
    cell = tmp_path / "cells" / "active_d1_b2"
    cell.mkdir(parents=True)
    done = {"cell": "active_d1_b2", "selection": "active", "delta_s": 1.0, "budget": 2, "mislabeled_episodes": 1,
            "mean_accuracy": 0.95}
    (cell / "result.json").write_text(json.dumps(done))
    # no dataset, config or coverage: anything but the skip would fail
    assert driver.run_cell("active_d1_b2", "active", 1.0, 2, source=None, out=tmp_path, config=None,
                           coverage=None, seed=0, switch_prob=0.05) == done


def test_only_keeps_its_order_and_rejects_unknown_cells(driver):
    grid = driver.cells([2, 20], [0, 0.3, 1], 20, 1.0)
    assert [c[0] for c in driver.select_cells(grid, ["random_d0_b20", "active_d1_b2"])] == [
        "random_d0_b20", "active_d1_b2"]
    assert driver.select_cells(grid, []) == grid
    with pytest.raises(driver.app.UsageError, match="active_d1_b7"):
        driver.select_cells(grid, ["active_d1_b7"])


def test_tables_gather_cells_finished_by_earlier_runs(driver, tmp_path):
    grid = driver.cells([2, 20], [0, 1], 20, 1.0)
    for name in ("active_d1_b2", "random_d0_b20"):
        (tmp_path / "cells" / name).mkdir(parents=True)
        (tmp_path / "cells" / name / "result.json").write_text(json.dumps({"cell": name}))
    (tmp_path / "cells" / "active_d1_b20").mkdir(parents=True)  # begun, not finished
    assert [r["cell"] for r in driver.finished_results(tmp_path, grid)] == ["active_d1_b2", "random_d0_b20"]


def test_tables_markdown_and_figure(driver, tmp_path):
    results = [{"selection": s, "delta_s": d, "budget": b, "mislabeled_episodes": m, "mean_accuracy": 0.9 + 0.01 * m}
               for m, (s, d, b) in enumerate([("active", 1.0, 2), ("active", 0.0, 2), ("random", 1.0, 2),
                                               ("random", 0.0, 2), ("active", 1.0, 5), ("active", 0.3, 5)])]
    results[0].update(cell="active_d1_b2", self_check={"episodes": 2, "below_threshold": ["episode_000001"],
                                                       "mean_accuracy": 0.5})
    tab = driver.tables(results, [2, 5], [0.3, 1.0], 5, 1.0)
    assert "| active_d1_b2 | 1 / 2 | 50.00% | 0 | 90.00% |" in driver.markdown(tab)
    assert tab["grid"]["active+soft"]["mislabeled_episodes"] == [0, 4]
    assert tab["grid"]["random+hard"]["mislabeled_episodes"] == [3, None]
    assert tab["delta_sweep"]["mean_accuracy"] == [pytest.approx(0.95), pytest.approx(0.94)]
    assert "| active+soft | 0 / 90.00% | 4 / 94.00% |" in driver.markdown(tab)
    driver.figure(tab, tmp_path / "fig.png")
    assert (tmp_path / "fig.png").stat().st_size > 1000


def test_annotator_noise_moves_boundaries_but_keeps_their_order():
    import numpy as np

    from sage_jax.labeling.boundaries import jitter_boundaries
    b = [(0, 0), (40, 1), (42, 2), (90, 3)]
    moved = [jitter_boundaries(b, 100, 5.0, np.random.default_rng(s)) for s in range(200)]
    for m in moved:
        frames = [f for f, _ in m]
        assert frames[0] == 0 and all(a < c for a, c in zip(frames, frames[1:])) and frames[-1] <= 99
        assert [s for _, s in m] == [0, 1, 2, 3]
    shifts = np.array([[f - f0 for (f, _), (f0, _) in zip(m, b)] for m in moved])
    assert shifts[:, 3].std() == pytest.approx(5.0, rel=0.25)  # unclipped boundary: the asked-for spread
    assert np.any(shifts[:, 1] != 0)
    assert jitter_boundaries(b, 100, 0.0, np.random.default_rng(0)) == b


def test_noisy_oracle_is_per_episode_and_cells_refuse_another_noise(driver, tmp_path):
    import numpy as np

    from sage_jax.data.synthetic import make_synthetic_dataset
    from sage_jax.data.dataset import Dataset
    from sage_jax.labeling.workspace import ground_truth_boundaries
    ds = make_synthetic_dataset(tmp_path / "syn", episodes=4, image_size=16)
    exact = ground_truth_boundaries(ds, [0, 1, 2], ds.root)
    noisy = ground_truth_boundaries(ds, [0, 1, 2], ds.root, noise_frames=3.0, seed=1)
    assert noisy != exact and noisy == ground_truth_boundaries(ds, [0, 1, 2], ds.root, noise_frames=3.0, seed=1)
    alone = ground_truth_boundaries(ds, [2], ds.root, noise_frames=3.0, seed=1)
    assert alone[ds.episode_ids[2]] == noisy[ds.episode_ids[2]]
    with pytest.raises(ValueError, match="annotator noise"):
        ground_truth_boundaries(ds, [0], ds.root, noise_frames=-1.0)
    cell = tmp_path / "out" / "cells" / "active_d1_b2"
    cell.mkdir(parents=True)
    (cell / "result.json").write_text(json.dumps({"cell": "active_d1_b2"}))  # written by an exact oracle
    with pytest.raises(driver.app.UsageError, match="annotator noise"):
        driver.run_cell("active_d1_b2", "active", 1.0, 2, source=None, out=tmp_path / "out", config=None,
                        coverage=None, seed=0, switch_prob=0.05, annotator_noise_s=0.5)
    assert np.isfinite(ds.fps)
