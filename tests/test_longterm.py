import csv
import math
import os

import numpy as np
import pytest

from egoloc import classifiers
from egoloc.experiments import longterm


def test_the_walk_measures_what_it_names(presets, perceived_histogram, tmp_path):
    """Distance, classes visited and experienced evaluation starts, recounted by brute force
    from every viewpoint of the walk."""
    from egoloc.places import GridPlaces
    ws = presets["ws806"]
    _, clf = perceived_histogram(ws, 300)
    path = classifiers.model_path("ws806", "histogram", root=str(tmp_path / "train"))
    os.makedirs(os.path.dirname(path))
    clf.save(path, classifiers.provenance("ws806", "grid", "none"))
    cfg = longterm.LongtermConfig("ws806", "histogram", n_train_episodes=30, n_eval_episodes=12,
                                  n_particles=500)
    out = tmp_path / "lt"
    m = longterm.run(cfg, out=str(out), runs_root=str(tmp_path / "train"), progress=False)
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    views = list(csv.DictReader(open(out / "viewpoints.csv")))
    by_episode = {}
    for v in views:
        by_episode.setdefault(int(v["episode"]), []).append(
            (float(v["x"]), float(v["y"]), float(v["theta"])))
    assert sorted(by_episode) == list(range(42))
    for i in range(41):                          # one walk: each episode starts at the last end
        assert by_episode[i + 1][0] == by_episode[i][-1]
    train_views = [p for i in range(30) for p in by_episode[i]]
    # distance: the drives of the training episodes, viewpoint to viewpoint
    walked = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for i in range(30)
                 for a, b in zip(by_episode[i], by_episode[i][1:]))
    assert m["distance_m"] == pytest.approx(walked, abs=1e-3) and walked > 0
    # classes visited: every class a training viewpoint lay in
    places = GridPlaces(ws)
    assert m["classes_visited"] == len({int(places.classify(np.array(p))[0])
                                        for p in train_views})
    # experienced starts: a training viewpoint within near_m and near_deg, by a plain loop
    for i, row in zip(range(30, 42), rows[30:]):
        x, y, th = by_episode[i][0]
        near = any(math.hypot(px - x, py - y) <= cfg.near_m and
                   abs((pt - th + math.pi) % (2 * math.pi) - math.pi) <= math.radians(cfg.near_deg)
                   for px, py, pt in train_views)
        assert int(row["start_visited"]) == near
    assert m["n_eval_visited"] == sum(int(r["start_visited"]) for r in rows[30:])
    assert m["top1"] == 100.0 * np.mean([int(r["success"]) for r in rows[30:]])
