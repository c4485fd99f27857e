"""The coarseness report: one row per setting with the sweep's own numbers, and a figure."""
from egoloc.experiments import coarseness
from egoloc.fileio import write_csv


def test_the_report_pairs_single_and_active_runs_of_each_setting(tmp_path):
    results, timing = [], []
    for i, (cell, mode, top1, err) in enumerate([(1.0, "single", 12.5, 0.8),
                                                (1.0, "active", 30.25, 0.61),
                                                (2.0, "single", 33.0, 1.4),
                                                (2.0, "active", 55.5, 1.1)]):
        results.append({"run": f"r{i}", "workspace": "ws806", "classifier": "gcn",
                        "mode": mode, "cell_m": cell, "bin_deg": 22.5, "noise_level": 1.0,
                        "top1": top1, "position_median_m": err, "heading_median_deg": 7.0,
                        "n_classes": int(1344 / cell ** 2)})
        timing.append({"run": f"r{i}", "classifier_train_s": 40 + i,
                       "planner_train_s": 0 if mode == "single" else 90 + i,
                       "ms_per_test_cycle": 2.5})
    write_csv(tmp_path / "results.csv", results)
    write_csv(tmp_path / "timing.csv", timing)
    text = coarseness.report(str(tmp_path))
    rows = [line.split(" | ") for line in text.splitlines()[2:4]]
    assert [r[2:9] for r in rows] == [
        ["1", "16", "1344", "12.5", "30.2", "0.80 / 7", "0.61 / 7"],
        ["2", "16", "336", "33.0", "55.5", "1.40 / 7", "1.10 / 7"]]
    assert [r[10] for r in rows] == ["91", "93"]           # the active run's planner
    means = [line.split(" | ")[1:5] for line in text.splitlines()
             if line.startswith("| active | ")]
    assert means == [["1 m cells", "1", "30.2", "0.61"], ["2 m cells", "1", "55.5", "1.10"],
                     ["16 bins", "2", "42.9", "0.85"]]  # (30.25 + 55.5) / 2, (0.61 + 1.1) / 2
    assert (tmp_path / "coarseness.png").stat().st_size > 10_000
