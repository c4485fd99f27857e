"""make bench's side by side with a baseline tree (egoloc.experiments.against_baseline)."""
import os

import numpy as np
import pytest

from egoloc.experiments import against_baseline as ab


def test_the_ratios_are_medians_of_each_side_faster_either_way():
    runs = {"speed_dataset.py": {
        "baseline": [{"views_per_s": 500.0, "cpu_ms_per_view": 2.0},
                     {"views_per_s": 700.0, "cpu_ms_per_view": 1.0},
                     {"views_per_s": 600.0, "cpu_ms_per_view": 1.5}],
        "now": [{"views_per_s": 1500.0, "cpu_ms_per_view": 0.5},
                {"views_per_s": 1100.0, "cpu_ms_per_view": 0.4},
                {"views_per_s": 1200.0, "cpu_ms_per_view": 0.9}]}}
    rows = {what: (base, now, faster) for what, _, base, now, faster in ab.compare(runs)}
    views = rows["dataset build on 2 workers"]
    cpu = rows["dataset build, CPU per view"]
    np.testing.assert_allclose(views, (600.0, 1200.0, 2.0))       # higher is better: now/base
    np.testing.assert_allclose(cpu, (1.5, 0.5, 3.0))              # lower is better: base/now
    assert len(rows) == 2                                          # scripts not run: no rows


def test_an_unknown_baseline_is_refused_naming_the_way_out(tmp_path):
    with pytest.raises(ValueError, match="BASELINE="):
        ab.baseline_tree("no-such-commit", str(tmp_path))
    assert os.listdir(tmp_path) == []
