"""Single-view validation accuracy against training views and GCN width (picks both).

Validation views are the last ``n_val`` views of the training stream: drawn like the
training views, never trained on, and never the test views, which are left for Table 1.
"""
from __future__ import annotations

import os
from dataclasses import asdict, dataclass, replace

import numpy as np

from egoloc import classifiers, dataset
from egoloc.classifiers import NAMES as CLASSIFIERS
from egoloc.experiments.common import topk_accuracy
from egoloc.fileio import write_json, write_text
from egoloc.experiments.train import TrainConfig


@dataclass(frozen=True)
class CurveConfig:
    workspaces: tuple = ("ws806", "ws801")
    sizes: tuple = (10_000, 20_000, 40_000, 80_000)
    widths: tuple = (64, 256)       # GCN hidden widths; the histogram has none
    n_val: int = 4_000
    seed: int = 0


def _stream(config, ws):
    """The one dataset of a workspace: max(sizes) training views, then n_val more."""
    return dataset.DatasetConfig(ws, max(config.sizes) + config.n_val, 1, config.seed)


def _point_job(config, ws, n, clf_name, width, data_root):
    """One point of a curve: the classifier fit on the first n views of the stream, scored on
    its held-out tail."""
    big = dataset.get(_stream(config, ws), root=data_root, progress=False)
    top = max(config.sizes)
    cfg = replace(TrainConfig(ws, clf_name, n_train=n), seed=config.seed,
                  hidden=width or TrainConfig.hidden)
    clf = classifiers.fit(clf_name, big.train.maps[:n], big.train.y[:n], big.places.n_classes,
                          cfg.seed, False, **cfg.gcn_params())
    acc = topk_accuracy(clf.scores_batch(big.train.maps[top:]), big.train.y[top:])
    return {"workspace": ws, "classifier": clf_name, "width": width, "n_train": n,
            "n_classes": big.places.n_classes, "val_top1": acc[1], "val_top5": acc[5]}


def run(config=CurveConfig(), out="runs/learning_curve", data_root="data", progress=True,
        runner=None):
    """Train every classifier (the GCN at every width) on growing prefixes of one training
    stream and score it on the stream's held-out tail, each point a job of ``runner``
    (``egoloc.jobs.Runner``, default: every core); write curve.json, curve.md, curve.png."""
    from egoloc.jobs import Runner
    runner = runner or Runner()
    for ws in config.workspaces:
        dataset.get(_stream(config, ws), root=data_root, progress=progress, runner=runner)
    points = [(config, ws, n, clf, width, data_root) for ws in config.workspaces
              for n in config.sizes for clf in CLASSIFIERS
              for width in (config.widths if clf == "gcn" else (None,))]
    rows = runner.map(_point_job, points, desc="learning curve", progress=progress,
                      name=lambda j: f"({j[1]}, {j[2]}, {j[3]} {j[4] or ''})")
    write_json(os.path.join(out, "config.json"), asdict(config))
    write_json(os.path.join(out, "curve.json"), rows)
    write_text(os.path.join(out, "curve.md"), curve_markdown(rows, config))
    _plot(rows, config, os.path.join(out, "curve.png"))
    return rows


def _series(rows, config):
    """(workspace, label, rows) per curve."""
    for ws in config.workspaces:
        for c in CLASSIFIERS:
            for width in config.widths if c == "gcn" else (None,):
                yield ws, c + (f" {width}" if width else ""), [
                    r for r in rows if r["workspace"] == ws and r["classifier"] == c
                    and r["width"] == width]


def curve_markdown(rows, config):
    lines = [f"Single-view top-1 on {config.n_val} validation views (the training stream's "
             "held-out tail; not the test views) against training views", "",
             "| workspace | classifier (GCN width) | " +
             " | ".join(f"{n:,}" for n in config.sizes) + " |",
             "|---|---|" + "---|" * len(config.sizes)]
    for ws, label, vals in _series(rows, config):
        lines.append(f"| {ws} | {label} | " +
                     " | ".join(f"{r['val_top1']:.3f}" for r in vals) + " |")
    return "\n".join(lines) + "\n"


def _plot(rows, config, path):
    from egoloc import viz
    fig, ax = viz.plt.subplots(figsize=(5.5, 3.8))
    for ws, label, vals in _series(rows, config):
        style = "--s" if label == "histogram" else ("-o" if label.endswith(str(max(config.widths)))
                                                     else ":^")
        ax.plot([r["n_train"] for r in vals], [r["val_top1"] for r in vals], style,
                label=f"{ws} {label}")
    ax.set_xscale("log")
    ax.set_xlabel("training views")
    ax.set_ylabel("single-view top-1 (validation)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    viz.save(fig, path)


def noise_probe(workspace="ws806", n_train=10_000, n_test=1_000, levels=(0.0, 1.0), seed=0,
                data_root="data", out="runs/noise_probe"):
    """How much place information survives perception: top-1 of a 10-NN on each map's bag of
    node features (270 counts), on clean labels (level 0) and perceived ones; written to
    ``out``/metrics.json with the mean nodes per map."""
    from sklearn.neighbors import KNeighborsClassifier
    top1 = {}
    for level in levels:
        ds = dataset.get(dataset.DatasetConfig(workspace, n_train, n_test, seed,
                                               noise_level=level), root=data_root,
                         progress=False)
        bag = lambda maps: np.stack([m.x.sum(axis=0) for m in maps])
        knn = KNeighborsClassifier(10).fit(bag(ds.train.maps), ds.train.y)
        top1[level] = {"top1": float(np.mean(knn.predict(bag(ds.test.maps)) == ds.test.y)),
                       "nodes_per_map": float(np.mean([m.n_nodes for m in ds.test.maps]))}
    write_json(os.path.join(out, "metrics.json"),
               {"workspace": workspace, "n_train": n_train, "n_test": n_test, "seed": seed,
                "levels": {str(k): v for k, v in top1.items()}})
    return top1
