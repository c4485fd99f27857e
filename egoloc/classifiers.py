"""Single-view place classifiers by name: the ``Classifier`` interface, fit, save, load, paths.

The implementations (``gcn``: torch, ``histogram``: NumPy) load only when asked for.
"""
from __future__ import annotations

import os
from typing import Protocol, runtime_checkable

import numpy as np

from egoloc.fileio import atomic

NAMES = ("gcn", "histogram")


@runtime_checkable
class Classifier(Protocol):
    """Scores every place class for an EgoMap; a higher score means a likelier class."""

    def scores(self, emap) -> np.ndarray:
        """(K,) float64 scores of one map."""

    def scores_batch(self, maps) -> np.ndarray:
        """(n, K) float64 scores of many maps."""

    def save(self, path) -> None: ...


def _check(name):
    if name not in NAMES:
        raise ValueError(f"classifier must be one of {', '.join(NAMES)}, got {name!r}")


def fit(name, maps, y, n_classes, seed=0, progress=True, **gcn_params):
    """A classifier ``name`` fitted on maps and class ids y; ``gcn_params`` (hidden, epochs,
    batch_size, lr) go to GCNConfig and are ignored by the histogram."""
    _check(name)
    if name == "gcn":
        from egoloc.gcn import GCNClassifier, GCNConfig
        config = GCNConfig(n_classes=n_classes, seed=seed, **gcn_params)
        return GCNClassifier(config, progress=progress).fit(maps, y)
    from egoloc.histogram import HistogramClassifier
    return HistogramClassifier(n_classes).fit(maps, y)


def run_dir(workspace, classifier, classes="grid", root="runs/train"):
    """Folder of one trained classifier: ROOT/WS-CLF, with a -kmeans suffix for k-means places."""
    suffix = "" if classes == "grid" else f"-{classes}"
    return os.path.join(root, f"{workspace}-{classifier}{suffix}")


def model_path(workspace, classifier, classes="grid", root="runs/train"):
    ext = "pt" if classifier == "gcn" else "npz"
    return os.path.join(run_dir(workspace, classifier, classes, root), f"model.{ext}")


def save(clf, path):
    """Write a classifier's file atomically."""
    with atomic(path) as tmp:
        clf.save(tmp)


def load(workspace, classifier, classes="grid", root="runs/train"):
    """The classifier saved by ``egoloc train``; FileNotFoundError says how to make it."""
    _check(classifier)
    path = model_path(workspace, classifier, classes, root)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no trained {classifier} for {workspace} at {path}; run "
                                f"`egoloc train {workspace} --classifier {classifier}` first")
    if classifier == "gcn":
        from egoloc.gcn import GCNClassifier
        return GCNClassifier.load(path)
    from egoloc.histogram import HistogramClassifier
    return HistogramClassifier.load(path)
