"""``make reproduce``: the paper's Table 1 (active / passive / single-view x GCN / histogram x
five workspaces), written to ``runs/table1/``.

Per workspace: dataset -> both classifiers -> planner training episodes (active, learning)
-> test episodes in every mode from the same seeded start poses and noise streams.
Jobs run on an ``egoloc.jobs.Runner``: spawned local workers or a Dask cluster.

This module runs the phases (``run_many``) and replays one test episode (``episode``). Its
parts: ``table1_config`` (the settings, the rows, the paper's figures), ``table1_cells`` (one
cell's robot, its planner, its test episodes), ``table1_training`` (the classifier and planner
jobs, the best fixed action and the trained planner's check on validation episodes) and
``table1_report`` (statistics, paired tests, tables and output files). What other code
imports from ``egoloc.experiments.table1`` is importable from here too.
"""
from __future__ import annotations

import os
import time
from dataclasses import replace

import numpy as np

from egoloc import locks
from egoloc.episode import TABLE1_ACTIONS
from egoloc.experiments.common import claim_output
from egoloc.fileio import check_output_dir
from egoloc.experiments.table1_cells import (robot_of, run_test_block, set_planner, test_episode,
                                             train_config)
from egoloc.experiments.table1_config import ROBOT_MODE, WORKSPACES, Table1Config
from egoloc.experiments.table1_report import SHARED_ROUND, write_outputs, write_timing
from egoloc.experiments.table1_training import FOLLOWUP_PHASE, FOLLOWUPS, training_job
# re-exported: what other code imports from egoloc.experiments.table1
from egoloc.experiments.table1_cells import fixed_path, improved_path, lookahead_path  # noqa: F401
from egoloc.experiments.table1_config import (CLASSIFIER_NAMES, MODES, PAPER,  # noqa: F401
                                              ROW_NAMES)
from egoloc.experiments.table1_report import (load_rows, paired_tests,  # noqa: F401
                                              pose_markdown, rebuild, summarise,
                                              table_markdown, tests_markdown)


TEST_BLOCK = 250   # test episodes per job


def run(config=Table1Config(), out="runs/table1", data_root="data", runs_root="runs/train",
        force=False, runner=None, rebuild=True, rrpf_dir=None):
    """The whole experiment; returns the metrics and writes runs/table1/ (``run_many`` of one
    run). Every output folder is checked first: one holding results of other settings is
    refused unless ``force``. ``rrpf_dir``: for a Bayes-filter run, the RRPF run whose rows
    its report pairs with its own (when there, on the same test episodes)."""
    return run_many([(config, out, data_root, runs_root)], force, runner, rebuild=rebuild,
                    pair_with={0: rrpf_dir} if rrpf_dir else None)[0]


@locks.scope()
def run_many(plans, force=False, runner=None, written=None, rebuild=True, pair_with=None):
    """Table 1 runs, each a (config, out, data_root, runs_root), their jobs pooled in rounds on
    ``runner`` (``egoloc.jobs.Runner``, default: every core): the blocks of each dataset; one
    classifier per (workspace, classifier) and training setting (runs that share one train it
    once; the later ones record it as reused); one planner per run and (workspace,
    classifier); then blocks of TEST_BLOCK test episodes per (workspace, classifier, mode).
    A run's outputs are written as soon as its last test block returns, then
    ``written(index, metrics)`` is called; returns the metrics of every run. metrics.json
    holds results only (the same whatever ran them); the seconds go to timing.json: each
    job's own seconds (a reused classifier or planner: those of its training), their sum
    over the test blocks, and the wall time from the start of the rounds to the run's
    outputs (with ``pooled_runs``, the number of runs that shared the rounds). A damaged or
    foreign classifier or planner is announced and rebuilt; without ``rebuild``, the run
    stops with ArtifactError instead. The runs' folders and their classifiers' folders are
    locked (``egoloc.locks``) until it returns: a live run that holds one is waited for.
    A Bayes-filter run (``filter="bayes"``) first fits its temperatures (a followup of each
    classifier, before its planners); ``pair_with`` {plan index: folder of an RRPF run}
    pairs that run's rows with the RRPF's on the same test episodes in its report."""
    from egoloc import classifiers, dataset, workspace
    from egoloc.jobs import Runner
    runner = runner or Runner()
    for ws in sorted({ws for config, *_ in plans for ws in config.workspaces}):
        if getattr(workspace.load(ws), "lattice", ()) is None:   # unknown names fail here
            raise ValueError(f"{ws} has no lattice in meta.json: episodes need one "
                             f"(docs/frames.md)")
    folders = [out for _, out, _, _ in plans] + [
        classifiers.run_dir(ws, clf, root=runs_root) for config, _, _, runs_root in plans
        for ws in config.workspaces for clf in config.classifiers]
    for folder in folders:
        check_output_dir(folder)
    locks.claim_all(folders)                 # all at once, in one order
    for config, out, data_root, runs_root in plans:
        claim_output(out, config, force, ignore=("workers",))  # not a setting (older files)
        for ws in config.workspaces:
            for clf in config.classifiers:
                claim_output(classifiers.run_dir(ws, clf, root=runs_root),
                             train_config(config, ws, clf), force)
    finished = [None if force else finished_run(out) for _, out, _, _ in plans]
    if all(m is not None for m in finished):        # made by the command this one waited for
        for p, m in enumerate(finished):
            if written is not None:
                written(p, m)
        return finished
    t0 = time.perf_counter()
    phases = {}
    checksums = {}                           # (data_root, dataset config) -> checksum
    for config, _, data_root, _ in plans:
        for ws in config.workspaces:
            dcfg = train_config(config, ws, config.classifiers[0]).dataset_config()
            if (data_root, dcfg) not in checksums:
                t_ws = time.perf_counter()
                checksums[data_root, dcfg] = dataset.get(dcfg, root=data_root,
                                                         runner=runner).checksum
                _add_phase(phases, "datasets", ws, sum(c for _, c in runner.seconds),
                           time.perf_counter() - t_ws)
    cells = [(p, ws, clf) for p, (config, *_) in enumerate(plans)
             for ws in config.workspaces for clf in config.classifiers]
    trainings = {}                           # one job per classifier folder and setting
    for p, ws, clf in cells:
        config, _, data_root, runs_root = plans[p]
        tcfg = train_config(config, ws, clf)
        trainings.setdefault((runs_root, tcfg), (config, ws, clf, data_root, runs_root,
                                                 checksums[data_root, tcfg.dataset_config()],
                                                 force, rebuild))
    folders = {}                             # one training setting per classifier folder
    for runs_root, tcfg in trainings:
        folder = os.path.abspath(classifiers.run_dir(tcfg.workspace, tcfg.classifier,
                                                     root=runs_root))
        if folders.setdefault(folder, tcfg) != tcfg:
            raise ValueError(f"two runs would train different classifiers into {folder}: "
                             f"give them different runs_root folders")
    # one job per classifier: train it, then the planners of every run that uses it, so that
    # a worker goes on with planners while the other still trains a long classifier; the
    # longest first (the GCNs of the largest training sets)
    followups = {key: [(mode, p, ws, clf) for p, ws, clf in cells for mode in FOLLOWUPS
                       if _needs(plans[p][0], mode)
                       and (plans[p][3], train_config(plans[p][0], ws, clf)) == key]
                 for key in trainings}
    keys = sorted(trainings, key=lambda k: (k[1].classifier != "gcn", -k[1].n_train))
    t_round = time.perf_counter()
    done = runner.map(training_job, [
        (trainings[k], [(mode, (plans[p][0], ws, clf, plans[p][3], plans[p][1], rebuild)
                         + ((plans[p][2],) if mode in ("lookahead", "improved") else ()))
                        for mode, p, ws, clf in followups[k]]) for k in keys],
        desc="classifiers and planners",
        name=lambda job: f"({job[0][1]}, {job[0][2]} in {job[0][4]})")
    phases[SHARED_ROUND] = {"wall_seconds": time.perf_counter() - t_round}
    trained, planners = {}, {}
    for k, (clf_result, results, cpu) in zip(keys, done):
        trained[k] = clf_result
        _add_phase(phases, "classifiers", k[1].workspace, cpu["classifier"])
        for mode, seconds in cpu.items():
            if mode != "classifier":
                _add_phase(phases, FOLLOWUP_PHASE[mode], k[1].workspace, seconds)
        for (mode, p, ws, clf), result in zip(followups[k], results):
            planners[mode, p, ws, clf] = result
    clf_metrics, seen = {}, set()
    for p, ws, clf in cells:                 # runs after the first that use one are marked
        config, _, _, runs_root = plans[p]
        key = (runs_root, train_config(config, ws, clf))
        clf_metrics.setdefault(p, []).append(
            {**trained[key], "reused": True} if key in seen else dict(trained[key]))
        seen.add(key)
    planners = {p: [(mode, planners[mode, *c]) for c in cells for mode in FOLLOWUPS
                    if c[0] == p and (mode, *c) in planners] for p in range(len(plans))}
    blocks = [(p, (config, ws, clf, mode, a, min(a + TEST_BLOCK, config.n_test_episodes),
                   runs_root, out))
              for p, (config, out, _, runs_root) in enumerate(plans)
              for ws in config.workspaces for clf in config.classifiers for mode in config.modes
              for a in range(0, config.n_test_episodes, TEST_BLOCK)]
    left = {p: sum(1 for q, _ in blocks if q == p) for p in range(len(plans))}
    results, metrics = {}, [None] * len(plans)

    def arrived(i, result):
        p = blocks[i][0]
        results[i] = result
        left[p] -= 1
        if left[p] == 0:
            metrics[p] = _write_run(plans[p], [results.pop(j) for j, (q, _) in
                                               enumerate(blocks) if q == p],
                                    clf_metrics[p], planners.get(p, []),
                                    time.perf_counter() - t0, len(plans), runner,
                                    (pair_with or {}).get(p))
            if written is not None:
                written(p, metrics[p])

    t_round = time.perf_counter()
    runner.map(run_test_block, [job for _, job in blocks], desc="test episodes", done=arrived,
               name=lambda j: f"({j[1]}, {j[2]}, {j[3]}, {j[4]}.. of {j[7]})")
    for (_, job), (_, cpu) in zip(blocks, runner.seconds):
        _add_phase(phases, "test episodes", job[1], cpu)
    phases["test episodes"]["wall_seconds"] = time.perf_counter() - t_round
    for p, (_, out, _, _) in enumerate(plans):   # the pool's phases, once all have run
        write_timing(out, phases)
    return metrics


def finished_run(out):
    """The metrics of the run in ``out`` when another command finished it while this one
    waited for the folder (``locks.waited_since``): its files complete, of this results
    version, table1.md written last and after the wait began; else None (then this command
    makes the run itself). Its settings are the run's own: ``claim_output`` checked them."""
    import json
    from egoloc.experiments.common import results_version
    since = locks.waited_since(out)
    files = {n: os.path.join(out, n) for n in ("metrics.json", "episodes.csv", "table1.md")}
    if since is None or not all(os.path.exists(f) for f in files.values()):
        return None
    try:
        with open(files["metrics.json"]) as f:
            version = json.load(f).get("version")
    except (OSError, ValueError, AttributeError):
        return None
    last = os.path.getmtime(files["table1.md"])
    if version != results_version() or last < since \
            or last < os.path.getmtime(files["metrics.json"]):
        return None
    return summarise(load_rows(files["episodes.csv"]))


def _needs(config, followup):
    """Whether a run of ``config`` needs ``followup`` of FOLLOWUPS: a row's planner or fixed
    action, or the Bayes filter's temperature (first: every robot of its run needs it)."""
    return (config.filter == "bayes" if followup == "temperature"
            else followup in config.modes)


def _add_phase(phases, phase, ws, cpu_seconds, wall_seconds=None):
    """Add a job's CPU seconds (and a wall time) to ``phases[phase]`` of workspace ``ws``."""
    entry = phases.setdefault(phase, {})
    cpu = entry.setdefault("cpu_seconds", {})
    cpu[ws] = cpu.get(ws, 0.0) + cpu_seconds
    if wall_seconds is not None:
        entry["wall_seconds"] = entry.get("wall_seconds", 0.0) + wall_seconds


def _write_run(plan, test_blocks, clf_metrics, planners, wall_s, pooled, runner,
               rrpf_dir=None):
    """The outputs of one run of ``run_many`` (of ``pooled`` runs) from its job results
    (``rrpf_dir``: the RRPF run a Bayes run is paired with, ``write_outputs``)."""
    config, out, _, _ = plan
    timing = {"classifiers": [{k: m.pop(k) for k in ("workspace", "classifier",
                                                      "train_seconds", "reused") if k in m}
                              for m in clf_metrics],
              "planners": [r[1] for mode, r in planners if mode == "active"],
              "best_fixed": [r[1] for mode, r in planners if mode == "fixed"],
              "improved": [r[1] for mode, r in planners if mode == "improved"],
              "test_episodes_seconds": sum(seconds for _, seconds in test_blocks)}
    if temperatures := [r for mode, r in planners if mode == "temperature"]:
        timing["temperature"] = [r[1] for r in temperatures]
    for m, t in zip(clf_metrics, timing["classifiers"]):
        m.update(workspace=t["workspace"], classifier=t["classifier"])
    extra = {"classifiers": clf_metrics,
             "episodes": [r[0] for mode, r in planners if mode == "active"],
             "best_fixed": [{k: r[0][k] for k in ("workspace", "classifier", "action",
                                                  "val_top1")}
                            for mode, r in planners if mode == "fixed"],
             "improved_check": [{k: r[0][k] for k in ("workspace", "classifier", "base_action",
                                                      "margin", "check_top1", "check_p",
                                                      "n_check", "train_success")}
                                for mode, r in planners if mode == "improved"]}
    if temperatures:
        extra["temperature"] = [{k: r[0][k] for k in ("workspace", "classifier", "temperature",
                                                      "nll", "n_views", "n_unseen",
                                                      "val_top1")}
                                for r in temperatures]
    return write_outputs([r for rows, _ in test_blocks for r in rows], extra, config, out,
                         wall_s, timing={**timing, "pooled_runs": pooled},
                         runner=repr(runner), rrpf_dir=rrpf_dir)


def main(quick=False, runner=None, workspaces=WORKSPACES, out=None, force=False,
         rebuild=True, filter="rrpf"):
    """``egoloc reproduce``: the full run into runs/table1/ (``quick``: the smoke version
    into runs/table1-quick/, classifiers in runs/train-quick/) on ``runner``; returns
    table1.md's text. ``filter="bayes"``: the same Table 1 with the Bayesian particle filter
    into runs/table1-bayes[-quick]/ (the same classifiers), paired with the RRPF's rows of
    runs/table1[-quick]/ when that run is there."""
    cfg = replace(Table1Config.quick() if quick else Table1Config(),
                  workspaces=tuple(workspaces), filter=filter)
    suffix = "-quick" if quick else ""
    rrpf_dir = "runs/table1" + suffix
    out = out or ("runs/table1" + ("" if filter == "rrpf" else f"-{filter}") + suffix)
    run(cfg, out=out, runs_root="runs/train" + suffix, force=force, runner=runner,
        rebuild=rebuild, rrpf_dir=None if filter == "rrpf" else rrpf_dir)
    with open(os.path.join(out, "table1.md")) as f:
        return f.read()


def episode(ws_name, mode="active", clf_name="gcn", index=0, runs_root="runs/train",
            table1_dir="runs/table1", viz_path=None):
    """``egoloc episode``: replay test episode ``index`` of the Table 1 run in ``table1_dir``
    (its saved config, its planner for active mode); returns the printed report, and draws
    the episode (the paper's Fig. 6) into ``viz_path`` when given."""
    saved = os.path.join(table1_dir, "config.json")
    cfg = Table1Config.load(saved) if os.path.exists(saved) else Table1Config()
    if not 0 <= index < cfg.n_test_episodes:
        raise ValueError(f"the test-episode index must be in 0..{cfg.n_test_episodes - 1} for "
                         f"the Table 1 run in {table1_dir}, got {index}")
    try:
        robot = robot_of(cfg, ws_name, clf_name, runs_root, table1_dir)
    except FileNotFoundError as e:
        raise FileNotFoundError(f"{e} (or `make reproduce`, which trains everything)") from None
    set_planner(robot, mode, cfg, table1_dir, ws_name, clf_name)
    ws = robot.ws
    start, rng = test_episode(ws, cfg, index)
    res = robot.episode(start, ROBOT_MODE.get(mode, mode), rng, episode_index=index,
                        record=True)
    lines = [f"{ws.name} {mode} {clf_name}, test episode {index}:"]
    for t, c in enumerate(res.cycles):
        act = TABLE1_ACTIONS[c.action] if c.action >= 0 else None
        lines.append(f"  t={t + 1} pose ({c.pose[0]:6.2f}, {c.pose[1]:6.2f}, "
                     f"{np.degrees(c.pose[2]):6.1f} deg)  true class {c.true_class:4d}  "
                     f"top-1 {c.top1:4d} {'correct' if c.top1 == c.true_class else 'wrong  '}"
                     + (f"  action (r {act[0]:g} deg, f {act[1]:g} m)" if act else ""))
    lines.append(f"  reward {res.reward:+.0f}")
    if viz_path:
        from egoloc import viz
        viz.episode_figure(ws, robot.places, res, TABLE1_ACTIONS, viz_path,
                           title=f"{ws.name} {mode} {clf_name} episode {index}: "
                                 f"{'success' if res.success else 'failure'}")
        lines.append(f"wrote {viz_path}")
    return "\n".join(lines)
