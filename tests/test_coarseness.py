"""The coarseness report against a plain recomputation from a random sweep's rows."""
import itertools

import numpy as np

from egoloc.experiments import coarseness
from egoloc.fileio import write_csv


def _random_sweep(rng):
    """Runs of 2 workspaces x 2 noise levels x 3 cell sizes x 2 bin sizes x 2 modes, in
    shuffled order, with random results; a few settings lack their active run."""
    results, timing = [], []
    grid = itertools.product(("ws806", "ws801"), (0.5, 1.0), (1.0, 2.0, 4.0), (22.5, 30.0),
                             coarseness.MODES)
    for i, (ws, noise, cell, bin_deg, mode) in enumerate(grid):
        if mode == "active" and rng.random() < 0.2:
            continue
        results.append({"run": f"r{i}", "workspace": ws, "classifier": "gcn", "mode": mode,
                        "cell_m": cell, "bin_deg": bin_deg, "noise_level": noise,
                        "top1": round(rng.uniform(5, 80), 3),
                        "position_median_m": round(rng.uniform(0.2, 2), 3),
                        "heading_median_deg": round(rng.uniform(3, 40), 3),
                        "n_classes": int(100 / cell ** 2 * 360 / bin_deg)})
        timing.append({"run": f"r{i}", "classifier_train_s": rng.uniform(10, 90),
                       "planner_train_s": 0 if mode == "single" else rng.uniform(50, 200),
                       "ms_per_test_cycle": rng.uniform(1, 5)})
    order = rng.permutation(len(results))
    return [results[i] for i in order], [timing[i] for i in order]


def test_each_row_holds_its_settings_single_and_active_runs(tmp_path):
    results, timing = _random_sweep(np.random.default_rng(0))
    write_csv(tmp_path / "results.csv", results)
    write_csv(tmp_path / "timing.csv", timing)
    text = coarseness.report(str(tmp_path))
    rows = [line.strip("| ").split(" | ") for line in text.splitlines()[2:]
            if line.startswith("| ws")]
    settings = {(r["workspace"], r["noise_level"], r["cell_m"], round(360 / r["bin_deg"]))
                for r in results}
    assert len(rows) == len(settings)
    for ws, noise, cell, bins, _, single, active, *_ in rows:
        key = (ws, float(noise), float(cell), int(bins))
        by_mode = {r["mode"]: r for r in results if
                   (r["workspace"], r["noise_level"], r["cell_m"],
                    round(360 / r["bin_deg"])) == key}
        assert single == f"{by_mode['single']['top1']:.1f}"
        assert active == (f"{by_mode['active']['top1']:.1f}" if "active" in by_mode else "-")
    assert (tmp_path / "coarseness.png").stat().st_size > 10_000


def test_the_means_equal_a_plain_average_over_the_other_settings(tmp_path):
    results, timing = _random_sweep(np.random.default_rng(1))
    write_csv(tmp_path / "results.csv", results)
    write_csv(tmp_path / "timing.csv", timing)
    text = coarseness.report(str(tmp_path))
    got = {tuple(line.strip("| ").split(" | ")[:2]): line.strip("| ").split(" | ")[2:]
           for line in text.split("Means over")[1].splitlines() if line.startswith("| ")
           and not line.startswith("| mode") and not line.startswith("|---")}
    for mode in coarseness.MODES:
        for cell in (1.0, 2.0, 4.0):
            picked = [r for r in results if r["mode"] == mode and r["cell_m"] == cell]
            want = [str(len(picked)), f"{np.mean([r['top1'] for r in picked]):.1f}",
                    f"{np.mean([r['position_median_m'] for r in picked]):.2f}",
                    f"{np.mean([r['heading_median_deg'] for r in picked]):.1f}"]
            assert got[(mode, f"{cell:g} m cells")] == want
        for bins in (12, 16):
            picked = [r for r in results if r["mode"] == mode
                      and round(360 / r["bin_deg"]) == bins]
            assert got[(mode, f"{bins} bins")][:2] == [
                str(len(picked)), f"{np.mean([r['top1'] for r in picked]):.1f}"]
