"""``make reproduce``: the paper's Table 1 (active / passive / single-view x GCN / histogram x
five workspaces), written to ``runs/table1/``.

Per workspace: dataset -> both classifiers -> planner training episodes (active, learning)
-> test episodes in every mode from the same seeded start poses and noise streams.
Jobs run in spawned worker processes (OpenMP is not fork-safe with Numba and torch loaded).
"""
from __future__ import annotations

import csv
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
import multiprocessing as mp

import numpy as np
from tqdm import tqdm

from egoloc.experiments import write_csv, write_json, write_text

PAPER = {  # Table 1 of the paper, top-1 accuracy in percent (None = N/A)
    ("gcn", "active"): (67.8, 69.2, 68.3, 68.8, 61.6),
    ("gcn", "passive"): (58.7, 57.0, 51.5, 62.3, 52.4),
    ("gcn", "single"): (50.6, 50.2, 39.1, 50.9, 38.4),
    ("histogram", "active"): (None, 40.4, 39.3, 54.3, None),
    ("histogram", "passive"): (None, 34.4, 32.7, 48.6, None),
    ("histogram", "single"): (None, 26.0, 19.0, 31.6, None),
}
WORKSPACES = ("ws800", "ws801", "ws802", "ws806", "ws808")


@dataclass(frozen=True)
class Table1Config:
    """Paper defaults: 10,000 planner training episodes, L = 4, 10,000 particles."""
    workspaces: tuple = WORKSPACES
    classifiers: tuple = ("gcn", "histogram")
    modes: tuple = ("active", "passive", "single")
    n_train_views: int = 20_000
    n_test_views: int = 2_000
    n_train_episodes: int = 10_000
    n_test_episodes: int = 1_000
    n_particles: int = 10_000
    n_cycles: int = 4
    seed: int = 0
    workers: int = 2

    def __post_init__(self):
        for name in ("n_train_views", "n_test_views", "n_test_episodes", "n_particles",
                     "n_cycles", "workers"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")

    @classmethod
    def quick(cls):
        """Smoke version: the whole pipeline on small numbers (minutes, not an hour)."""
        return cls(n_train_views=2_000, n_test_views=300, n_train_episodes=200,
                   n_test_episodes=100, n_particles=2_000)


def _init_worker():
    import torch
    from numba import config as numba_config, set_num_threads
    torch.set_num_threads(1)
    set_num_threads(1) if numba_config.NUMBA_NUM_THREADS > 1 else None


def _classifier_job(cfg, ws_name, data_root, runs_root):
    """Dataset and both classifiers of one workspace; returns their metrics."""
    from egoloc.experiments import train
    out = []
    for clf in cfg.classifiers:
        tcfg = train.TrainConfig(ws_name, clf, n_train=cfg.n_train_views,
                                 n_test=cfg.n_test_views, seed=cfg.seed)
        out.append(train.run(tcfg, root=runs_root, data_root=data_root, progress=False))
    return out


def start_poses(ws, n, seed, stream):
    """Seeded start poses of episodes: stream 0 for training, 1 for testing."""
    return ws.sample_free_poses(n, np.random.default_rng([seed, 10 + stream]))


def planner_path(out, ws_name, clf_name):
    return os.path.join(out, "planners", f"{ws_name}-{clf_name}.npz")


def test_episode(ws, cfg, index):
    """Start pose and random stream of test episode ``index`` (shared by every mode and
    classifier, and by ``egoloc episode --seed index``)."""
    start = start_poses(ws, index + 1, cfg.seed, 1)[index]
    return start, np.random.default_rng([cfg.seed, 30, index])


def _episode_job(cfg, ws_name, clf_name, data_root, runs_root, out):
    """Train the planner of one (workspace, classifier), save it, then test every mode."""
    from egoloc.episode import TABLE1_ACTIONS
    from egoloc.experiments import make_robot

    robot = make_robot(ws_name, clf_name, TABLE1_ACTIONS, cfg.n_particles, cfg.n_cycles,
                       cfg.seed, runs_root)
    ws, planner = robot.ws, robot.planner
    t0 = time.perf_counter()
    train_starts = start_poses(ws, cfg.n_train_episodes, cfg.seed, 0)
    train_success = []
    for i, pose in enumerate(train_starts):
        res = robot.episode(pose, "active", np.random.default_rng([cfg.seed, 20, i]),
                            episode_index=i, learn=True)
        train_success.append(res.success)
    train_s = time.perf_counter() - t0
    path = planner_path(out, ws_name, clf_name)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    planner.save(path + ".tmp.npz")
    os.replace(path + ".tmp.npz", path)
    rows = []
    for mode in cfg.modes:
        for i in range(cfg.n_test_episodes):
            pose, rng = test_episode(ws, cfg, i)
            res = robot.episode(pose, mode, rng)
            end = res.cycles[-1]
            rows.append({"workspace": ws_name, "classifier": clf_name, "mode": mode,
                         "episode": i, "success": int(res.success), "top1": end.top1,
                         "true_class": end.true_class,
                         "start_x": round(float(pose[0]), 4), "start_y": round(float(pose[1]), 4),
                         "start_theta": round(float(pose[2]), 5),
                         "actions": " ".join(str(c.action) for c in res.cycles[:-1])})
    n = len(train_success)
    curve = [float(np.mean(train_success[i:i + 1000])) for i in range(0, n, 1000)]
    return rows, {"workspace": ws_name, "classifier": clf_name, "train_seconds": train_s,
                  "planner_items": planner.n_items, "train_success_per_1000": curve,
                  "test_seconds": time.perf_counter() - t0 - train_s}


def wilson(k, n, z=1.96):
    """95 % Wilson score interval (lo, hi) of a proportion k / n."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (c - h, c + h)


def summarise(rows):
    """metrics[clf][mode][ws] = {top1, lo, hi, n} in percent, from per-episode rows."""
    metrics = {}
    for r in rows:
        m = metrics.setdefault(r["classifier"], {}).setdefault(r["mode"], {})
        m.setdefault(r["workspace"], []).append(int(r["success"]))
    for clf, modes in metrics.items():
        for mode, per_ws in modes.items():
            for ws, s in per_ws.items():
                lo, hi = wilson(sum(s), len(s))
                per_ws[ws] = {"top1": 100 * sum(s) / len(s), "lo": 100 * lo, "hi": 100 * hi,
                              "n": len(s)}
    return metrics


def table_markdown(metrics, config):
    """Table 1 in the paper's layout: ours with 95 % intervals, the paper's beside."""
    head = "| classifier | mode | " + " | ".join(w.removeprefix("ws") for w in
                                               config.workspaces) + " |"
    lines = [head, "|---|---|" + "---|" * len(config.workspaces)]
    for clf in config.classifiers:
        for mode in config.modes:
            cells = []
            for ws in config.workspaces:
                m = metrics.get(clf, {}).get(mode, {}).get(ws)
                paper = PAPER[(clf, mode)][WORKSPACES.index(ws)] if ws in WORKSPACES else None
                ours = f"**{m['top1']:.1f}** [{m['lo']:.1f}, {m['hi']:.1f}]" if m else "-"
                cells.append(f"{ours} (paper {paper if paper is not None else 'N/A'})")
            name = "GCN" if clf == "gcn" else "sem. histo."
            lines.append(f"| {name} | {mode}{' (ours)' if mode == 'active' else ''} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines)


def load_rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def write_outputs(rows, extra, config, out, wall_s):
    os.makedirs(out, exist_ok=True)
    write_csv(os.path.join(out, "episodes.csv"), rows)
    metrics = summarise(rows)
    write_json(os.path.join(out, "config.json"), asdict(config))
    write_json(os.path.join(out, "metrics.json"), {"top1": metrics, "jobs": extra,
                                                   "wall_seconds": wall_s})
    n = config.n_test_episodes
    text = (f"# Table 1: top-1 localization accuracy (%)\n\n"
            f"Ours: {n} test episodes per cell, 95 % Wilson intervals in brackets; the paper's "
            f"figures (Habitat-Sim / HM3D) in parentheses. Planner trained for "
            f"{config.n_train_episodes} episodes, L = {config.n_cycles}, "
            f"{config.n_particles} particles. Wall time {wall_s / 60:.1f} min.\n\n"
            + table_markdown(metrics, config) + "\n")
    write_text(os.path.join(out, "table1.md"), text)
    return metrics


def run(config=Table1Config(), out="runs/table1", data_root="data", runs_root="runs/train"):
    """The whole experiment; returns the metrics and writes runs/table1/."""
    t0 = time.perf_counter()
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(config.workers, mp_context=ctx, initializer=_init_worker) as pool:
        futs = [pool.submit(_classifier_job, config, ws, data_root, runs_root)
                for ws in config.workspaces]
        clf_metrics = [m for f in tqdm(futs, desc="datasets + classifiers") for m in f.result()]
        futs = [pool.submit(_episode_job, config, ws, clf, data_root, runs_root, out)
                for ws in config.workspaces for clf in config.classifiers]
        rows, extra = [], []
        for f in tqdm(futs, desc="planner training + test episodes"):
            r, e = f.result()
            rows += r
            extra.append(e)
    extra = {"classifiers": clf_metrics, "episodes": extra}
    return write_outputs(rows, extra, config, out, time.perf_counter() - t0)


def main(argv=None):
    import argparse
    p = argparse.ArgumentParser(prog="egoloc reproduce", description=__doc__)
    p.add_argument("--quick", action="store_true", help="smoke version (minutes)")
    p.add_argument("--out", default="runs/table1")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    cfg = Table1Config.quick() if args.quick else Table1Config()
    cfg = replace(cfg, workers=args.workers)
    out = args.out + ("-quick" if args.quick and args.out == "runs/table1" else "")
    metrics = run(cfg, out=out, runs_root="runs/train-quick" if args.quick else "runs/train")
    print(open(os.path.join(out, "table1.md")).read())
    return metrics
