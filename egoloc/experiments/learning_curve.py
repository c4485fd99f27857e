"""Single-view test accuracy against the number of training views (picks the dataset size)."""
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
    sizes: tuple = (2_500, 5_000, 10_000, 20_000, 40_000)
    n_test: int = 2_000
    seed: int = 0


def run(config=CurveConfig(), out="runs/learning_curve", data_root="data", progress=True):
    """Train every classifier on growing prefixes of one big training set; write
    curve.json, curve.md and curve.png."""
    rows = []
    for ws in config.workspaces:
        big = dataset.get(dataset.DatasetConfig(ws, max(config.sizes), config.n_test,
                                                config.seed), root=data_root, progress=progress)
        for n in config.sizes:
            sub = dataset.Split(big.train.poses[:n], big.train.y[:n], big.train.maps[:n])
            for clf_name in CLASSIFIERS:
                cfg = replace(TrainConfig(ws, clf_name, n_train=n), seed=config.seed)
                clf = classifiers.fit(clf_name, sub.maps, sub.y, big.places.n_classes,
                                      cfg.seed, False, **cfg.gcn_params())
                acc = topk_accuracy(clf.scores_batch(big.test.maps), big.test.y)
                rows.append({"workspace": ws, "classifier": clf_name, "n_train": n,
                             "top1": acc[1], "top5": acc[5]})
                if progress:
                    print(rows[-1], flush=True)
    write_json(os.path.join(out, "config.json"), asdict(config))
    write_json(os.path.join(out, "curve.json"), rows)
    lines = ["| workspace | classifier | " + " | ".join(f"{n}" for n in config.sizes) + " |",
             "|---|---|" + "---|" * len(config.sizes)]
    for ws in config.workspaces:
        for c in CLASSIFIERS:
            vals = [r for r in rows if r["workspace"] == ws and r["classifier"] == c]
            lines.append(f"| {ws} | {c} | " + " | ".join(f"{r['top1']:.3f}" for r in vals) + " |")
    write_text(os.path.join(out, "curve.md"),
               "Single-view top-1 on the test views against training views\n\n" +
               "\n".join(lines) + "\n")
    _plot(rows, config, os.path.join(out, "curve.png"))
    return rows


def _plot(rows, config, path):
    from egoloc import viz
    fig, ax = viz.plt.subplots(figsize=(5, 3.5))
    for ws in config.workspaces:
        for c, style in zip(CLASSIFIERS, ("-o", "--s")):
            vals = [r for r in rows if r["workspace"] == ws and r["classifier"] == c]
            ax.plot([r["n_train"] for r in vals], [r["top1"] for r in vals], style,
                    label=f"{ws} {c}")
    ax.set_xscale("log")
    ax.set_xlabel("training views")
    ax.set_ylabel("single-view top-1")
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
