"""Single-view place classifiers by name: the ``Classifier`` interface, fit, save, load, paths.

The implementations (``gcn``: torch, ``histogram``: NumPy) load only when asked for.
"""
from __future__ import annotations

import os
from typing import Protocol, runtime_checkable

import numpy as np


NAMES = ("gcn", "histogram")


@runtime_checkable
class Classifier(Protocol):
    """Scores every place class for an EgoMap; a higher score means a likelier class."""

    def scores(self, emap) -> np.ndarray:
        """(K,) float64 scores of one map."""

    def scores_batch(self, maps) -> np.ndarray:
        """(n, K) float64 scores of many maps."""

    def save(self, path, provenance=None) -> str:
        """Write a checksummed artifact (egoloc.fileio); returns the checksum."""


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
    return HistogramClassifier(n_classes).fit(maps, y, seed)


def run_dir(workspace, classifier, classes="grid", root="runs/train"):
    """Folder of one trained classifier: ROOT/WS-CLF, with a -kmeans suffix for k-means places."""
    from egoloc.workspace.frames import key
    suffix = "" if classes == "grid" else f"-{classes}"
    return os.path.join(root, f"{key(workspace)}-{classifier}{suffix}")


def model_path(workspace, classifier, classes="grid", root="runs/train"):
    return os.path.join(run_dir(workspace, classifier, classes, root), "model.npz")


def provenance(workspace, classes, dataset_checksum):
    """What a saved classifier must agree with to be used: its workspace, place partition,
    simulator version and the dataset it learnt from."""
    from egoloc.workspace.world import SIM_VERSION
    from egoloc.workspace.frames import key
    return {"workspace": key(workspace), "classes": classes, "sim_version": SIM_VERSION,
            "dataset_checksum": dataset_checksum}


def save(clf, path, provenance):
    """Write a classifier's file atomically, with its ``provenance``; returns its checksum."""
    return clf.save(path, provenance)


def load(workspace, classifier, classes="grid", root="runs/train", dataset_checksum=None):
    """The classifier saved by ``egoloc train``, verified: intact, and made for this
    workspace, place partition and simulator version (and from the dataset of that checksum,
    when given); ``ArtifactError`` names the command that rebuilds it. Its ``checksum_``
    identifies it to the planners trained on it, ``provenance_`` is its file's header."""
    from egoloc.workspace.world import SIM_VERSION
    _check(classifier)
    path = model_path(workspace, classifier, classes, root)
    rebuild = (f"egoloc train {workspace} --classifier {classifier}"
               + ("" if classes == "grid" else f" --classes {classes}")
               + ("" if root == "runs/train" else f" --runs {root}"))
    if not os.path.exists(path):
        raise FileNotFoundError(f"no trained {classifier} for {workspace} at {path}; run "
                                f"`{rebuild}` first")
    from egoloc.workspace.frames import key
    expect = {"workspace": key(workspace), "classes": classes, "sim_version": SIM_VERSION}
    if dataset_checksum is not None:
        expect["dataset_checksum"] = dataset_checksum
    if classifier == "gcn":
        from egoloc.gcn import GCNClassifier
        return GCNClassifier.load(path, expect, rebuild)
    from egoloc.histogram import HistogramClassifier
    return HistogramClassifier.load(path, expect, rebuild)
