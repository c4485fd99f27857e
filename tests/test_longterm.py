import csv
import json
import os

import numpy as np

from egoloc import classifiers
from egoloc.experiments import longterm


def test_walk_metrics_add_up(presets, perceived_histogram, tmp_path):
    _, clf = perceived_histogram(presets["ws806"], 300)
    path = classifiers.model_path("ws806", "histogram", root=str(tmp_path / "train"))
    os.makedirs(os.path.dirname(path))
    clf.save(path, classifiers.provenance("ws806", "grid", "none"))
    cfg = longterm.LongtermConfig("ws806", "histogram", n_train_episodes=30, n_eval_episodes=12,
                                  n_particles=500)
    out = tmp_path / "lt"
    m = longterm.run(cfg, out=str(out), runs_root=str(tmp_path / "train"), progress=False)
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    assert len(rows) == 42 and m["n_eval_visited"] + m["n_eval_not_visited"] == 12
    train_rows = [r for r in rows if r["phase"] == "train"]
    assert abs(m["distance_m"] - sum(float(r["distance_m"]) for r in train_rows)) < 1e-6
    assert m["distance_m"] > 0
    ev = [r for r in rows if r["phase"] == "eval"]
    assert m["top1"] == 100.0 * np.mean([int(r["success"]) for r in ev])
    assert json.load(open(out / "metrics.json"))["stuck_escapes"] == sum(
        int(r["stuck_escapes"]) for r in rows)
    assert (out / "path.png").stat().st_size > 10_000
    by_class = [r for r in ev if r["start_class_visited"] == "1"]
    if by_class:
        assert m["top1_class_visited"] == 100.0 * np.mean([int(r["success"]) for r in by_class])
    assert m["eval_starts_in_visited_classes"] == len(by_class)
    for prev, row in zip(rows, rows[1:]):       # one walk: each episode starts at the last end
        assert (row["start_x"], row["start_y"], row["start_theta"]) == \
            (prev["x"], prev["y"], prev["theta"])
    stuck = [int(r["stuck"]) for r in rows]
    assert m["stuck_per_episode"] == np.mean(stuck)
    assert all(int(r["stuck"]) <= int(r["collisions"]) for r in rows)
