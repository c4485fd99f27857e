import math

import numpy as np
import pytest

from egoloc.experiments import common, table1


def test_wilson_interval_matches_textbook_values():
    lo, hi = common.wilson(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-4) and hi == pytest.approx(0.5962, abs=1e-4)
    lo, hi = common.wilson(0, 20)
    assert lo == pytest.approx(0.0, abs=1e-12) and hi == pytest.approx(0.1611, abs=1e-4)
    assert all(math.isnan(v) for v in common.wilson(0, 0))


def test_summary_and_table_are_rebuilt_from_episode_rows():
    rows = [{"workspace": "ws801", "classifier": "gcn", "mode": m, "success": s}
            for m, succ in (("active", [1, 1, 0, 1]), ("passive", [1, 0, 0, 0]))
            for s in succ]
    metrics = table1.summarise(rows)
    assert metrics["gcn"]["active"]["ws801"]["top1"] == 75.0
    assert metrics["gcn"]["passive"]["ws801"]["n"] == 4
    cfg = table1.Table1Config(workspaces=("ws801",), classifiers=("gcn",),
                              modes=("active", "passive"))
    md = table1.table_markdown(metrics, cfg)
    assert "**75.0**" in md and "(paper 69.2)" in md and "(paper 57.0)" in md


def test_test_episodes_share_start_poses_whatever_their_number(ws801):
    cfg = table1.Table1Config()
    start, rng = table1.test_episode(ws801, cfg, 7)
    all_starts = common.start_poses(ws801, 50, cfg.seed, "test_starts")
    np.testing.assert_array_equal(start, all_starts[7])
    assert rng.random() == np.random.default_rng([cfg.seed, 30, 7]).random()


def test_table_is_rebuilt_from_the_written_files(tmp_path):
    rows = [{"workspace": "ws806", "classifier": "gcn", "mode": m, "episode": i,
             "success": int((i * 7 + len(m)) % 3 == 0)}
            for m in ("active", "passive", "single") for i in range(30)]
    cfg = table1.Table1Config(workspaces=("ws806",), classifiers=("gcn",))
    metrics = table1.write_outputs(rows, {}, cfg, str(tmp_path), 1.0)
    assert table1.summarise(table1.load_rows(tmp_path / "episodes.csv")) == metrics
    assert table1.table_markdown(metrics, cfg) in (tmp_path / "table1.md").read_text()
