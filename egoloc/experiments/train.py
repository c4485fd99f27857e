"""``egoloc train``: fit a single-view place classifier and measure it on the test views."""
from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass

import numpy as np

from egoloc import dataset
from egoloc.experiments import write_json

CLASSIFIERS = ("gcn", "histogram")


@dataclass(frozen=True)
class TrainConfig:
    """Paper defaults: GCN 2 layers, 5 epochs, batch 32, Adam lr 0.001."""
    workspace: str = "ws801"
    classifier: str = "gcn"
    classes: str = "grid"
    n_train: int = dataset.DatasetConfig.n_train
    n_test: int = dataset.DatasetConfig.n_test
    seed: int = 0
    epochs: int = 5
    batch_size: int = 32
    lr: float = 0.001
    hidden: int = 64

    def __post_init__(self):
        if self.epochs < 1:
            raise ValueError(f"epochs must be >= 1, got {self.epochs}")
        if self.classifier not in CLASSIFIERS:
            raise ValueError(f"classifier must be one of {', '.join(CLASSIFIERS)}, "
                             f"got {self.classifier!r}")

    def dataset_config(self):
        return dataset.DatasetConfig(self.workspace, self.n_train, self.n_test, self.seed,
                                     self.classes)


def run_dir(workspace, classifier, classes="grid", root="runs/train"):
    suffix = "" if classes == "grid" else f"-{classes}"
    return os.path.join(root, f"{workspace}-{classifier}{suffix}")


def model_path(workspace, classifier, classes="grid", root="runs/train"):
    ext = "pt" if classifier == "gcn" else "npz"
    return os.path.join(run_dir(workspace, classifier, classes, root), f"model.{ext}")


def fit(config, train_split, n_classes, progress=True):
    """A fitted classifier (GCNClassifier or HistogramClassifier) for the config."""
    if config.classifier == "gcn":
        from egoloc.gcn import GCNClassifier, GCNConfig
        gcfg = GCNConfig(n_classes=n_classes, hidden=config.hidden, epochs=config.epochs,
                         batch_size=config.batch_size, lr=config.lr, seed=config.seed)
        return GCNClassifier(gcfg, progress=progress).fit(train_split.maps, train_split.y)
    from egoloc.histogram import HistogramClassifier
    return HistogramClassifier(n_classes).fit(train_split.maps, train_split.y)


def load_classifier(workspace, classifier, classes="grid", root="runs/train"):
    """The trained classifier saved by ``egoloc train``; FileNotFoundError says how to make it."""
    path = model_path(workspace, classifier, classes, root)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no trained {classifier} for {workspace} at {path}; run "
                                f"`egoloc train {workspace} --classifier {classifier}` first")
    if classifier == "gcn":
        from egoloc.gcn import GCNClassifier
        return GCNClassifier.load(path)
    from egoloc.histogram import HistogramClassifier
    return HistogramClassifier.load(path)


def topk_accuracy(scores, y, ks=(1, 5)):
    """Fraction of rows whose true class is among the k best (ties broken by class index)."""
    order = np.argsort(-scores, axis=1, kind="stable")
    return {k: float(np.mean((order[:, :k] == y[:, None]).any(axis=1))) for k in ks}


def run(config, root="runs/train", data_root="data", progress=True):
    """Train, save the model and write config.json / metrics.json; returns the metrics."""
    ds = dataset.get(config.dataset_config(), root=data_root, progress=progress)
    n_classes = ds.places.n_classes
    t0 = time.perf_counter()
    clf = fit(config, ds.train, n_classes, progress)
    train_s = time.perf_counter() - t0
    scores = clf.scores_batch(ds.test.maps)
    acc = topk_accuracy(scores, ds.test.y)
    metrics = {"workspace": config.workspace, "classifier": config.classifier,
               "classes": config.classes, "n_classes": n_classes,
               "n_train": len(ds.train), "n_test": len(ds.test),
               "top1": acc[1], "top5": acc[5], "chance": 1.0 / n_classes,
               "train_seconds": train_s}
    out = run_dir(config.workspace, config.classifier, config.classes, root)
    os.makedirs(out, exist_ok=True)
    path = model_path(config.workspace, config.classifier, config.classes, root)
    tmp = path + ".tmp"
    clf.save(tmp)
    os.replace(tmp, path)
    write_json(os.path.join(out, "config.json"), asdict(config))
    write_json(os.path.join(out, "metrics.json"), metrics)
    return metrics
