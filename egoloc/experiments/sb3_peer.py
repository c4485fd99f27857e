"""The deep-RL peer: stable-baselines3's PPO trained through the Gymnasium env, scored on
Table 1's test episodes (``egoloc peer``, written to ``runs/sb3_peer/``).

Per (workspace, classifier) of a finished Table 1 run: PPO with an ``MlpPolicy`` (n_steps
600, batch 60, otherwise SB3's defaults, seed = the run's seed) learns on
``egoloc/ActiveLocalization-v0`` with float32 observations (the filter's class scores, what
every planner sees) for as many environment steps as the paper's planner: the run's
training episodes x (L - 1) decisions. The env draws its own start poses and noise from
Gymnasium's seeded generator, apart from Table 1's streams. The trained policy then acts
greedily (``deterministic=True``) on the run's test episodes, the same start poses and
random streams as every Table 1 row, so its successes pair with the rows of
``episodes.csv``: top-1 with its 95 % interval and the paired McNemar p against passive,
the best fixed action and the trained planner that improves on it.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from egoloc.experiments.common import mcnemar_p, results_version, wilson
from egoloc.fileio import write_json, write_text

PPO_PARAMS = {"n_steps": 600, "batch_size": 60}
AGAINST = ("passive", "fixed", "improved")


@dataclass(frozen=True)
class PeerConfig:
    table1: str = "runs/table1"      # the Table 1 run whose test episodes are scored
    runs_root: str = "runs/train"    # its classifiers


def silent(model):
    """``model`` with a logger that writes nothing: by default each learn() makes an empty
    SB3-<time> folder in the temporary directory."""
    from stable_baselines3.common.logger import Logger
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


class SB3Planner:
    """A stable-baselines3 policy as a ``Planner``: the greedy action for the float32 class
    scores."""

    def __init__(self, model):
        self.model = model

    def begin_episode(self, episode):
        pass

    def act(self, scores, episode, greedy=True):
        return int(self.model.predict(np.asarray(scores, np.float32), deterministic=True)[0])


def model_path(out, ws_name, clf_name):
    """Where ``egoloc peer`` saves the PPO policy of (workspace, classifier)."""
    from egoloc.workspace.frames import key
    return os.path.join(out, "models", f"{key(ws_name)}-{clf_name}.zip")


def _cell(cfg, ws_name, clf_name, runs_root, table1_dir, out):
    """Train PPO for one cell, save it under ``out`` and play the test episodes; returns the
    successes (n,) bool and the seconds of training and of the test episodes. The classifier
    under ``runs_root`` must be the one the Table 1 run in ``table1_dir`` used (its NNQL
    planner's provenance says so), else ArtifactError."""
    from stable_baselines3 import PPO
    from egoloc.env import ActiveLocalizationEnv
    from egoloc.experiments.common import load_planner
    from egoloc.experiments.table1_cells import robot_of, test_episode
    from egoloc.fileio import atomic
    t0 = time.perf_counter()
    robot = robot_of(cfg, ws_name, clf_name, runs_root, table1_dir)
    load_planner(table1_dir, ws_name, clf_name, robot.classifier)   # the run's classifier?
    env = ActiveLocalizationEnv(robot=robot, obs_dtype=np.float32, seed=cfg.seed)
    model = silent(PPO("MlpPolicy", env, seed=cfg.seed, verbose=0, device="cpu", **PPO_PARAMS))
    model.learn(total_timesteps=cfg.n_train_episodes * (cfg.n_cycles - 1))
    with atomic(model_path(out, ws_name, clf_name)) as tmp:
        model.save(tmp)
    t1 = time.perf_counter()
    robot = robot_of(cfg, ws_name, clf_name, runs_root, table1_dir)
    robot.planner = SB3Planner(model)
    success = []
    for i in range(cfg.n_test_episodes):
        pose, rng = test_episode(robot.ws, cfg, i)
        success.append(robot.episode(pose, "active", rng, episode_index=i).success)
    return np.array(success), t1 - t0, time.perf_counter() - t1


def _table1_successes(table1_dir):
    """{(classifier, workspace, mode): successes (n,) bool in episode order}."""
    from egoloc.experiments.table1_report import load_rows
    out = {}
    for r in load_rows(os.path.join(table1_dir, "episodes.csv")):
        out.setdefault((r["classifier"], r["workspace"], r["mode"]), {})[int(r["episode"])] = \
            bool(int(r["success"]))
    return {k: np.array([v[i] for i in sorted(v)]) for k, v in out.items()}


def run(config=PeerConfig(), out="runs/sb3_peer", runner=None):
    """Every cell of the Table 1 run in ``config.table1``; writes peer.json, peer.md and the
    policies (``models/WS-CLF.zip``, SB3's format) to ``out``; returns peer.md's text."""
    from egoloc.experiments.table1_config import Table1Config
    from egoloc.jobs import Runner
    path = os.path.join(config.table1, "config.json")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no Table 1 run in {config.table1}; run `make reproduce` first")
    cfg = Table1Config.load(path)
    rows = _table1_successes(config.table1)
    cells = [(ws, clf) for clf in cfg.classifiers for ws in cfg.workspaces]
    runner = runner or Runner()
    t0 = time.perf_counter()
    done = runner.map(_cell, [(cfg, ws, clf, config.runs_root, config.table1, out)
                              for ws, clf in cells], desc="PPO cells",
                      name=lambda job: f"({job[1]}, {job[2]})")
    result = {}
    for (ws, clf), (success, train_s, test_s) in zip(cells, done):
        lo, hi = wilson(int(success.sum()), len(success))
        cell = {"top1": 100.0 * success.mean(), "lo": 100.0 * lo, "hi": 100.0 * hi,
                "n": len(success), "train_seconds": train_s, "test_seconds": test_s}
        for mode in AGAINST:
            if (other := rows.get((clf, ws, mode))) is None:
                continue                       # a run without that row
            if len(other) != len(success):
                raise ValueError(f"{config.table1}/episodes.csv has {len(other)} {mode} "
                                 f"episodes of {ws} {clf}, the peer played {len(success)}")
            cell[f"vs_{mode}"] = {"difference": 100.0 * (success.mean() - other.mean()),
                                  "mcnemar_p": mcnemar_p(success, other)}
        result.setdefault(clf, {})[ws] = cell
    os.makedirs(out, exist_ok=True)
    write_json(os.path.join(out, "peer.json"),
               {"ppo": {**PPO_PARAMS, "policy": "MlpPolicy", "seed": cfg.seed,
                        "env_steps": cfg.n_train_episodes * (cfg.n_cycles - 1)},
                "table1": config.table1, "cells": result, "version": results_version(),
                "wall_seconds": time.perf_counter() - t0})
    text = markdown(result, cfg)
    write_text(os.path.join(out, "peer.md"), text)
    return text


def markdown(result, cfg):
    """The peer's top-1 per cell and its paired differences against Table 1's rows."""
    from egoloc.experiments.table1_config import CLASSIFIER_NAMES as names
    lines = ["# The deep-RL peer: stable-baselines3 PPO on Table 1's test episodes", "",
             f"PPO (MlpPolicy, n_steps {PPO_PARAMS['n_steps']}, batch "
             f"{PPO_PARAMS['batch_size']}, seed {cfg.seed}) trained for "
             f"{cfg.n_train_episodes * (cfg.n_cycles - 1)} env steps per cell; top-1 (%) on "
             f"{cfg.n_test_episodes} test episodes with 95 % Wilson intervals, and the paired "
             "difference (points, exact McNemar p) against Table 1's rows.", "",
             "| classifier | row | " + " | ".join(cfg.workspaces) + " |",
             "|---|---|" + "---|" * len(cfg.workspaces)]
    for clf, per_ws in result.items():
        cells = [per_ws.get(ws) for ws in cfg.workspaces]
        lines.append(f"| {names.get(clf, clf)} | PPO peer | " + " | ".join(
            f"**{c['top1']:.1f}** [{c['lo']:.1f}, {c['hi']:.1f}]" if c else "-" for c in cells)
                     + " |")
        for mode in AGAINST:
            lines.append(f"| {names.get(clf, clf)} | PPO - {mode} | " + " | ".join(
                f"{d['difference']:+.1f} (p = {d['mcnemar_p']:.2g})"
                if c and (d := c.get(f"vs_{mode}")) else "-" for c in cells) + " |")
    return "\n".join(lines) + "\n"
