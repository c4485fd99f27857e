"""Experiments: each writes ``runs/<name>/config.json``, ``metrics.json`` and its tables."""
from __future__ import annotations

import csv
import json
import os


def write_json(path, obj):
    """Write JSON atomically (temporary file, then rename)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=True)
        f.write("\n")
    os.replace(tmp, path)


def write_text(path, text):
    """Write a text file atomically."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def write_csv(path, rows):
    """Write a list of dicts (same keys) as CSV atomically."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def make_robot(ws_name, clf_name, actions, n_particles=10_000, n_cycles=4, seed=0,
               runs_root="runs/train", planner=None, unstick=False, train_missing=False):
    """The robot every experiment runs: preset ``ws_name`` with grid places, the classifier
    trained under ``runs_root``, an RRPF of ``n_particles``, the default segmentation noise, and
    ``planner`` (a fresh NNQPlanner over ``actions`` when None). A missing classifier is
    trained first with the defaults of ``egoloc train`` when ``train_missing``; otherwise
    FileNotFoundError names the command that trains it."""
    from egoloc import workspace
    from egoloc.episode import Robot
    from egoloc.experiments.train import load_classifier
    from egoloc.places import GridPlaces
    from egoloc.planner import NNQPlanner
    from egoloc.rrpf import RRPF
    from egoloc.workspace import SegmentationNoise
    from egoloc.experiments import train
    ws = workspace.load(ws_name)
    places = GridPlaces(ws)
    if train_missing and not os.path.exists(train.model_path(ws_name, clf_name, root=runs_root)):
        train.run(train.TrainConfig(ws_name, clf_name, seed=seed), root=runs_root)
    clf = load_classifier(ws_name, clf_name, root=runs_root)
    if planner is None:
        planner = NNQPlanner(len(actions), places.n_classes, seed=seed)
    return Robot(ws, places, clf, RRPF(ws, places, n_particles, seed=seed), planner,
                 SegmentationNoise(), actions, n_cycles, unstick=unstick)
