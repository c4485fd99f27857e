"""``make reproduce``: the paper's Table 1 (active / passive / single-view x GCN / histogram x
five workspaces), written to ``runs/table1/``.

Per workspace: dataset -> both classifiers -> planner training episodes (active, learning)
-> test episodes in every mode from the same seeded start poses and noise streams.
Jobs run on an ``egoloc.jobs.Runner``: spawned local workers or a Dask cluster.
"""
from __future__ import annotations

import csv
import json
import os
import time
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from egoloc.classifiers import NAMES as CLASSIFIERS
from egoloc.episode import TABLE1_ACTIONS
from egoloc.experiments.common import (WITHIN_DEG, WITHIN_M, claim_output,
                                       load_planner, make_robot, mcnemar_p, planner_path,
                                       planner_provenance, pose_error_stats, results_version,
                                       start_poses, stream, wilson)
from egoloc.fileio import write_csv, write_json, write_text

PAPER = {  # Table 1 of the paper, top-1 accuracy in percent (None = N/A)
    ("gcn", "active"): (67.8, 69.2, 68.3, 68.8, 61.6),
    ("gcn", "passive"): (58.7, 57.0, 51.5, 62.3, 52.4),
    ("gcn", "single"): (50.6, 50.2, 39.1, 50.9, 38.4),
    ("histogram", "active"): (None, 40.4, 39.3, 54.3, None),
    ("histogram", "passive"): (None, 34.4, 32.7, 48.6, None),
    ("histogram", "single"): (None, 26.0, 19.0, 31.6, None),
}
WORKSPACES = ("ws800", "ws801", "ws802", "ws806", "ws808")
# Table 1's rows: the paper's three (active: the paper's NNQL planner), the best fixed
# policy (the one action with the best top-1 on validation episodes, per preset and
# classifier), the trained planner that improves on it and the look-ahead planner
MODES = ("active", "improved", "lookahead", "fixed", "passive", "single")
ROW_NAMES = {"active": "active (paper NNQL)", "improved": "trained (improves best fixed)",
             "lookahead": "look-ahead planner", "fixed": "best fixed action",
             "passive": "passive (random actions)", "single": "single view"}
CLASSIFIER_NAMES = {"gcn": "GCN", "histogram": "sem. histo."}   # as the paper's Table 1
ROBOT_MODE = {"improved": "active", "lookahead": "active", "fixed": "active"}  # planner acts


@dataclass(frozen=True)
class Table1Config:
    """Paper defaults: 10,000 planner training episodes, L = 4, 10,000 particles."""
    workspaces: tuple = WORKSPACES
    classifiers: tuple = CLASSIFIERS
    modes: tuple = MODES
    n_train_views: int | None = None   # None: each preset's default (dataset.default_n_train)
    n_test_views: int = 2_000
    n_train_episodes: int = 10_000
    n_test_episodes: int = 1_000
    n_particles: int = 10_000
    n_cycles: int = 4
    n_val_episodes: int = 300          # validation episodes per fixed action (the "fixed" row)
    n_check_episodes: int = 1_000      # the trained planner's check on other validation episodes
    seed: int = 0
    noise_level: float = 1.0           # segmentation noise of the datasets and the episodes
    cell_m: float = 2.0                # the place grid: cell size (m) x heading bin (deg)
    bin_deg: float = 30.0

    def __post_init__(self):
        from egoloc.workspace.noise import MAX_LEVEL
        lowest = {"n_train_views": 1, "n_test_views": 1, "n_train_episodes": 0,
                  "n_test_episodes": 1, "n_particles": 1, "n_cycles": 1, "n_val_episodes": 1,
                  "n_check_episodes": 1,
                  "seed": 0}
        for name, lo in lowest.items():
            value = getattr(self, name)
            if name == "n_train_views" and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
        if self.seed >= 2 ** 32:
            raise ValueError(f"seed must be below 2^32, got {self.seed}")
        for name, ok, allowed in (
                ("noise_level", lambda v: 0 <= v <= MAX_LEVEL, f"in 0..{MAX_LEVEL:g}"),
                ("cell_m", lambda v: 0 < v <= 1000, "> 0 and <= 1000 (m)"),
                ("bin_deg", lambda v: 0 < v <= 360, "> 0 and <= 360 (deg)")):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not ok(value):
                raise ValueError(f"{name} must be a number {allowed}, got {value!r}")
        for name in ("workspaces", "classifiers", "modes"):
            if not getattr(self, name):
                raise ValueError(f"{name} must not be empty")
        if unknown := [m for m in self.modes if m not in MODES]:
            raise ValueError(f"unknown mode {unknown[0]!r}; modes are {', '.join(MODES)}")
        if len(set(self.workspaces)) != len(self.workspaces):
            raise ValueError(f"workspaces must not repeat, got {', '.join(self.workspaces)}")

    @classmethod
    def quick(cls):
        """Smoke version: the whole pipeline on small numbers (minutes, not an hour)."""
        return cls(n_train_views=2_000, n_test_views=300, n_train_episodes=200,
                   n_test_episodes=100, n_particles=2_000, n_val_episodes=30,
                   n_check_episodes=30)

    @classmethod
    def load(cls, path):
        """The config a run saved as JSON (its tuples come back as tuples); ArtifactError when
        the file is damaged or not a Table 1 config."""
        from egoloc.fileio import ArtifactError
        tuples = {fld.name for fld in fields(cls) if isinstance(fld.default, tuple)}
        try:
            with open(path) as f:
                saved = json.load(f)
            saved.pop("workers", None)         # runs before egoloc.jobs recorded it
            return cls(**{k: tuple(v) if k in tuples else v for k, v in saved.items()})
        except (ValueError, TypeError, AttributeError) as e:
            raise ArtifactError(f"{path} is damaged or not a Table 1 config "
                                f"({type(e).__name__}); rerun `make reproduce`") from None


def _train_config(cfg, ws_name, clf_name):
    from egoloc.experiments.train import TrainConfig
    return TrainConfig(ws_name, clf_name, n_train=cfg.n_train_views, n_test=cfg.n_test_views,
                       seed=cfg.seed, noise_level=cfg.noise_level, cell_m=cfg.cell_m,
                       bin_deg=cfg.bin_deg)


def robot_of(cfg, ws_name, clf_name, runs_root):
    """The robot of a Table 1 run: its particles, cycles, seed, noise and place grid."""
    from egoloc.dataset import place_grid
    cell_m, bin_deg = place_grid(cfg)
    return make_robot(ws_name, clf_name, TABLE1_ACTIONS, cfg.n_particles, cfg.n_cycles,
                      cfg.seed, runs_root, noise_level=cfg.noise_level, cell_m=cell_m,
                      bin_deg=bin_deg)


def _classifier_job(cfg, ws_name, clf_name, data_root, runs_root, dataset_checksum,
                    force=False, rebuild=True):
    """Train one classifier of one workspace (its dataset, of that checksum, is built);
    returns its metrics (train_seconds: of its training). A classifier already trained with
    exactly these settings on that dataset is reused (marked so) unless ``force``; a damaged
    or foreign one is announced and retrained (an error without ``rebuild``)."""
    from egoloc.experiments import train
    tcfg = _train_config(cfg, ws_name, clf_name)
    if not force and (saved := train.finished(tcfg, runs_root, dataset_checksum,
                                              rebuild)) is not None:
        return {**saved, "reused": True}
    return train.run(tcfg, root=runs_root, data_root=data_root, progress=False, force=force,
                     rebuild=rebuild)


def test_episode(ws, cfg, index):
    """Start pose and random stream of test episode ``index`` (shared by every mode and
    classifier, and by ``egoloc episode --seed index``)."""
    start = start_poses(ws, index + 1, cfg.seed, "test_starts")[index]
    return start, stream(cfg.seed, "test_episode", index)


TEST_BLOCK = 250   # test episodes per job


PLANNER_SETTINGS = ("n_train_episodes", "n_particles", "n_cycles", "seed", "noise_level",
                    "cell_m", "bin_deg")


def _planner_job(cfg, ws_name, clf_name, runs_root, out, rebuild=True):
    """Train the planner of one (workspace, classifier) and save it; returns (its record, its
    training seconds). A planner saved by a run of the same settings, from the same
    classifier and versions, is reused (a rerun resumes; marked so, with the seconds it
    took then); a damaged or foreign one is announced and retrained (an error without
    ``rebuild``)."""
    from egoloc.fileio import ArtifactError, read_npz, rebuild_or_refuse
    from egoloc.planners.nnql import FORMAT_VERSION
    robot = robot_of(cfg, ws_name, clf_name, runs_root)
    settings = {k: getattr(cfg, k) for k in PLANNER_SETTINGS}
    path = planner_path(out, ws_name, clf_name)
    if os.path.exists(path):
        try:
            expect = {**planner_provenance(ws_name, robot.classifier), "settings": settings}
            saved = read_npz(path, "planner", FORMAT_VERSION, "", expect)[1]["config"]
            return saved["record"], {"workspace": ws_name, "classifier": clf_name,
                                     "train_seconds": saved.get("train_seconds", 0.0),
                                     "reused": True}
        except (ArtifactError, KeyError) as e:
            rebuild_or_refuse("planner", e if isinstance(e, ArtifactError) else
                              ArtifactError(f"{path} has no training record"), rebuild)
    t0 = time.perf_counter()
    train_starts = start_poses(robot.ws, cfg.n_train_episodes, cfg.seed, "train_starts")
    success = [robot.episode(pose, "active", stream(cfg.seed, "train_episode", i),
                             episode_index=i, learn=True).success
               for i, pose in enumerate(train_starts)]
    curve = [float(np.mean(success[i:i + 1000])) for i in range(0, len(success), 1000)]
    record = {"workspace": ws_name, "classifier": clf_name,
              "planner_items": robot.planner.n_items, "train_success_per_1000": curve}
    seconds = time.perf_counter() - t0
    robot.planner.save(path, {**planner_provenance(ws_name, robot.classifier),
                              "settings": settings, "record": record,
                              "train_seconds": seconds})
    return record, {"workspace": ws_name, "classifier": clf_name, "train_seconds": seconds}


FIXED_SETTINGS = ("n_val_episodes", "n_particles", "n_cycles", "seed", "noise_level", "cell_m",
                  "bin_deg")


def lookahead_path(table1_dir, ws_name, clf_name):
    """Where Table 1 saves the look-ahead planner of (workspace, classifier)."""
    return planner_path(table1_dir, ws_name, clf_name).removesuffix(".npz") + "-lookahead.npz"


def _lookahead_job(cfg, ws_name, clf_name, runs_root, out, rebuild, data_root):
    """Build the look-ahead planner of one (workspace, classifier) from the classifier's
    training views (their poses, and the classifier's own scores of them) and save it;
    returns (its record, its seconds). One of the same classifier and dataset is reused; a
    damaged or foreign one is announced and rebuilt (an error without ``rebuild``)."""
    from egoloc import dataset
    from egoloc.fileio import ArtifactError, rebuild_or_refuse
    from egoloc.planners.lookahead import LookAheadPlanner
    robot = robot_of(cfg, ws_name, clf_name, runs_root)
    path = lookahead_path(out, ws_name, clf_name)
    expect = planner_provenance(ws_name, robot.classifier)
    if os.path.exists(path):
        try:
            LookAheadPlanner.load(path, expect)
            return {"workspace": ws_name, "classifier": clf_name}, {
                "workspace": ws_name, "classifier": clf_name, "reused": True}
        except ArtifactError as e:
            rebuild_or_refuse("look-ahead planner", e, rebuild)
    t0 = time.perf_counter()
    ds = dataset.get(_train_config(cfg, ws_name, clf_name).dataset_config(), root=data_root,
                     progress=False)
    LookAheadPlanner.build(robot.ws, robot.places, robot.classifier, ds.train.poses,
                           ds.train.maps, TABLE1_ACTIONS, seed=cfg.seed).save(path, expect)
    return {"workspace": ws_name, "classifier": clf_name}, {
        "workspace": ws_name, "classifier": clf_name, "train_seconds": time.perf_counter() - t0}


def fixed_path(table1_dir, ws_name, clf_name):
    """Where Table 1 records the best fixed action of (workspace, classifier)."""
    return planner_path(table1_dir, ws_name, clf_name).removesuffix(".npz") + "-fixed.json"


def _fixed_job(cfg, ws_name, clf_name, runs_root, out, rebuild=True):
    """Choose the best fixed policy of one (workspace, classifier): every action of
    TABLE1_ACTIONS taken at every decision on cfg.n_val_episodes validation episodes (the
    policy study's streams ``val_starts``, ``val_episode``), the best top-1 chosen (a tie
    drawn from stream ``fixed_choice``); records it and returns (the record, its seconds).
    A record of the same settings and classifier is reused; a damaged one is announced."""
    from egoloc.fileio import ArtifactError, rebuild_or_refuse
    from egoloc.planners import FixedAction, greedy_action
    robot = robot_of(cfg, ws_name, clf_name, runs_root)
    settings = {k: getattr(cfg, k) for k in FIXED_SETTINGS}
    expect = {"classifier_checksum": robot.classifier.checksum_, "settings": settings}
    path = fixed_path(out, ws_name, clf_name)
    if os.path.exists(path):
        try:
            with open(path) as f:
                saved = json.load(f)
            if {k: saved.get(k) for k in expect} == expect:
                return saved, {"workspace": ws_name, "classifier": clf_name,
                               "train_seconds": saved["seconds"], "reused": True}
        except (ValueError, KeyError, TypeError) as e:
            rebuild_or_refuse("best fixed policy", ArtifactError(
                f"{path} is damaged ({type(e).__name__})"), rebuild)
    t0 = time.perf_counter()
    top1 = []
    for action in range(len(TABLE1_ACTIONS)):
        robot.planner = FixedAction(action)
        top1.append(100.0 * np.mean(_validation_success(robot, cfg, "val_starts", "val_episode",
                                                        cfg.n_val_episodes)))
    best = greedy_action(np.array(top1), stream(cfg.seed, "fixed_choice"))
    record = {**expect, "workspace": ws_name, "classifier": clf_name, "action": best,
              "val_top1": top1, "seconds": time.perf_counter() - t0}
    write_json(path, record)
    return record, {"workspace": ws_name, "classifier": clf_name,
                    "train_seconds": record["seconds"]}


def improved_path(table1_dir, ws_name, clf_name):
    """Where Table 1 saves the trained planner that improves the best fixed action."""
    return planner_path(table1_dir, ws_name, clf_name).removesuffix(".npz") + "-improved.npz"


IMPROVED_SETTINGS = PLANNER_SETTINGS + ("n_val_episodes", "n_check_episodes")


def _improved_expect(cfg, ws_name, clf):
    """What a saved trained planner must carry: the classifier, versions, the run's settings
    and the planner's own (margin, tree parameters)."""
    from egoloc.planners.improved import MARGIN, MODEL_PARAMS, PREFIX_BASE
    return {**planner_provenance(ws_name, clf),
            "settings": {k: getattr(cfg, k) for k in IMPROVED_SETTINGS},
            "model": {"margin": MARGIN, "prefix_base": PREFIX_BASE, **MODEL_PARAMS}}


def _validation_success(robot, cfg, start_stream, episode_stream, n, mode="active"):
    """(n,) bool: ``robot`` in ``mode`` on n validation episodes of the two streams."""
    starts = start_poses(robot.ws, n, cfg.seed, start_stream)
    return np.array([robot.episode(pose, mode, stream(cfg.seed, episode_stream, i),
                                   episode_index=i).success for i, pose in enumerate(starts)])


def _improved_job(cfg, ws_name, clf_name, runs_root, out, rebuild, data_root):
    """Train the planner that improves on the best fixed action of one (workspace,
    classifier) (``egoloc.planners.improved``; the best fixed action is chosen first when
    not yet) on cfg.n_train_episodes deviation episodes of the training stream, and check it
    on cfg.n_check_episodes validation episodes (streams ``check_starts``,
    ``check_episode``, apart from those that chose the fixed action) against the best fixed
    action and random actions: top-1 of each and the paired McNemar p. Returns (the record,
    its seconds); a saved planner of the same settings and classifier is reused."""
    from egoloc import dataset
    from egoloc.fileio import ArtifactError, rebuild_or_refuse
    from egoloc.planners import FixedAction
    from egoloc.planners.improved import ImprovedPlanner, PlaceTable
    fixed = _fixed_job(cfg, ws_name, clf_name, runs_root, out, rebuild)[0]
    robot = robot_of(cfg, ws_name, clf_name, runs_root)
    expect = _improved_expect(cfg, ws_name, robot.classifier)
    path = improved_path(out, ws_name, clf_name)
    if os.path.exists(path):
        try:
            saved = ImprovedPlanner.load(path, expect)
            with open(path.removesuffix(".npz") + ".json") as f:
                record = json.load(f)
            if record.get("checksum") != saved.checksum_:
                raise ArtifactError(f"{path}'s check record is of another planner")
            return record, {"workspace": ws_name, "classifier": clf_name,
                            "train_seconds": record["seconds"], "reused": True}
        except (ArtifactError, OSError, ValueError, KeyError) as e:
            rebuild_or_refuse("trained planner", e if isinstance(e, ArtifactError) else
                              ArtifactError(f"{path} has no check record"), rebuild)
    t0 = time.perf_counter()
    starts = start_poses(robot.ws, cfg.n_train_episodes, cfg.seed, "train_starts")
    data = ImprovedPlanner.collect(robot, fixed["action"], starts,
                                   (stream(cfg.seed, "train_episode", i)
                                    for i in range(len(starts))), cfg.seed)
    ds = dataset.get(_train_config(cfg, ws_name, clf_name).dataset_config(), root=data_root,
                     progress=False)
    table = PlaceTable.build(robot.ws, robot.places, TABLE1_ACTIONS, ds.train.poses)
    planner = ImprovedPlanner(TABLE1_ACTIONS, table, fixed["action"], seed=cfg.seed).fit(*data)
    train_seconds = time.perf_counter() - t0
    checked = {}
    for name, policy in (("improved", planner), ("fixed", FixedAction(fixed["action"])),
                         ("passive", None)):
        robot.planner = policy
        checked[name] = _validation_success(robot, cfg, "check_starts", "check_episode",
                                            cfg.n_check_episodes,
                                            "active" if policy else "passive")
    checksum = planner.save(path, expect)
    record = {"workspace": ws_name, "classifier": clf_name, "base_action": fixed["action"],
              "margin": planner.margin, "checksum": checksum,
              "train_success": float(np.mean(data[-1])), "train_seconds": train_seconds,
              "check_top1": {k: 100.0 * float(v.mean()) for k, v in checked.items()},
              "check_p": {f"improved_vs_{b}": mcnemar_p(checked["improved"], checked[b])
                          for b in ("fixed", "passive")},
              "n_check": cfg.n_check_episodes, "seconds": time.perf_counter() - t0}
    write_json(path.removesuffix(".npz") + ".json", record)
    return record, {"workspace": ws_name, "classifier": clf_name,
                    "train_seconds": record["seconds"]}


def _set_planner(robot, mode, cfg, table1_dir, ws_name, clf_name):
    """Give ``robot`` the planner of row ``mode`` of the Table 1 run of ``cfg`` in
    ``table1_dir``."""
    if mode == "active":
        robot.planner = load_planner(table1_dir, ws_name, clf_name, robot.classifier)
    elif mode == "improved":
        from egoloc.planners.improved import ImprovedPlanner
        robot.planner = ImprovedPlanner.load(improved_path(table1_dir, ws_name, clf_name),
                                             _improved_expect(cfg, ws_name, robot.classifier))
    elif mode == "lookahead":
        from egoloc.planners.lookahead import LookAheadPlanner
        robot.planner = LookAheadPlanner.load(
            lookahead_path(table1_dir, ws_name, clf_name),
            planner_provenance(ws_name, robot.classifier))
    elif mode == "fixed":
        from egoloc.planners import FixedAction
        path = fixed_path(table1_dir, ws_name, clf_name)
        try:
            with open(path) as f:
                robot.planner = FixedAction(json.load(f)["action"])
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise FileNotFoundError(f"no best fixed action for {ws_name} {clf_name} in {path} "
                                    f"({type(e).__name__}); run `make reproduce`") from None


def _test_job(cfg, ws_name, clf_name, mode, first, last, runs_root, out):
    """Test episodes first..last-1 of one (workspace, classifier, mode), with the saved
    planner; returns (their rows, the job's seconds)."""
    t0 = time.perf_counter()
    robot = robot_of(cfg, ws_name, clf_name, runs_root)
    _set_planner(robot, mode, cfg, out, ws_name, clf_name)
    rows = []
    for i in range(first, last):
        pose, rng = test_episode(robot.ws, cfg, i)
        res = robot.episode(pose, ROBOT_MODE.get(mode, mode), rng, episode_index=i)
        end = res.cycles[-1]
        rows.append({"workspace": ws_name, "classifier": clf_name, "mode": mode,
                     "episode": i, "success": int(res.success), "top1": end.top1,
                     "true_class": end.true_class,
                     "position_error_m": round(end.position_error, 4),
                     "heading_error_deg": round(end.heading_error, 3),
                     "start_x": round(float(pose[0]), 4), "start_y": round(float(pose[1]), 4),
                     "start_theta": round(float(pose[2]), 5),
                     "actions": " ".join(str(c.action) for c in res.cycles[:-1])})
    return rows, time.perf_counter() - t0


def summarise(rows):
    """metrics[clf][mode][ws] = {top1, lo, hi, n} in percent and the pose error statistics
    at the last viewpoint (``pose_error_stats``), from per-episode rows."""
    metrics = {}
    for r in rows:
        m = metrics.setdefault(r["classifier"], {}).setdefault(r["mode"], {})
        m.setdefault(r["workspace"], []).append(r)
    for clf, modes in metrics.items():
        for mode, per_ws in modes.items():
            for ws, cell in per_ws.items():
                s = [int(r["success"]) for r in cell]
                lo, hi = wilson(sum(s), len(s))
                errors = [(float(r["position_error_m"]), float(r["heading_error_deg"]))
                          for r in cell if r.get("position_error_m") not in (None, "")]
                per_ws[ws] = {"top1": 100 * sum(s) / len(s), "lo": 100 * lo, "hi": 100 * hi,
                              "n": len(s), **pose_error_stats(*zip(*errors) if errors else
                                                             ((), ()))}
    return metrics


COMPARISONS = (("active", "passive"), ("active", "fixed"), ("improved", "passive"),
               ("improved", "fixed"), ("lookahead", "passive"), ("lookahead", "fixed"),
               ("fixed", "passive"))


def paired_tests(rows):
    """tests[clf][ws]["A_vs_B"] for each (A, B) of COMPARISONS run on the same test episodes:
    top-1 difference A - B (points), episodes won by A only / by B only, and the exact
    McNemar p."""
    won = {}
    for r in rows:
        key = (r["classifier"], r["workspace"])
        won.setdefault(key, {}).setdefault(r["mode"], {})[int(r["episode"])] = \
            bool(int(r["success"]))
    tests = {}
    for (clf, ws), by_mode in sorted(won.items()):
        for a_mode, b_mode in COMPARISONS:
            ids = sorted(set(by_mode.get(a_mode, ())) & set(by_mode.get(b_mode, ())))
            if not ids:
                continue
            a = np.array([by_mode[a_mode][i] for i in ids])
            b = np.array([by_mode[b_mode][i] for i in ids])
            tests.setdefault(clf, {}).setdefault(ws, {})[f"{a_mode}_vs_{b_mode}"] = {
                "difference": 100.0 * (a.mean() - b.mean()),
                "a_only": int(np.sum(a & ~b)), "b_only": int(np.sum(~a & b)),
                "mcnemar_p": mcnemar_p(a, b), "n": len(ids)}
    return tests


def tests_markdown(tests, config):
    """Each comparison per classifier and workspace: top-1 difference and McNemar p."""
    lines = ["| classifier | comparison | " + " | ".join(config.workspaces) + " |",
             "|---|---|" + "---|" * len(config.workspaces)]
    for clf in config.classifiers:
        for a_mode, b_mode in COMPARISONS:
            key = f"{a_mode}_vs_{b_mode}"
            cells = [f"{t['difference']:+.1f} (p = {t['mcnemar_p']:.2g})"
                     if (t := tests.get(clf, {}).get(ws, {}).get(key)) else "-"
                     for ws in config.workspaces]
            if any(c != "-" for c in cells):
                lines.append(f"| {CLASSIFIER_NAMES[clf]} | {a_mode} - "
                             f"{b_mode} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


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
                paper = (PAPER[(clf, mode)][WORKSPACES.index(ws)]
                         if ws in WORKSPACES and (clf, mode) in PAPER else None)
                ours = f"**{m['top1']:.1f}** [{m['lo']:.1f}, {m['hi']:.1f}]" if m else "-"
                cells.append(ours + (f" (paper {paper})" if paper is not None else
                                     " (paper N/A)" if (clf, mode) in PAPER else ""))
            name = CLASSIFIER_NAMES[clf]
            lines.append(f"| {name} | {ROW_NAMES[mode]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pose_markdown(metrics, config):
    """The metric pose estimate at the last viewpoint, per cell: median position error (m) /
    median heading error (deg) / percent within WITHIN_M and WITHIN_DEG."""
    lines = ["| classifier | mode | " + " | ".join(w.removeprefix("ws") for w in
                                                  config.workspaces) + " |",
             "|---|---|" + "---|" * len(config.workspaces)]
    for clf in config.classifiers:
        for mode in config.modes:
            cells = []
            for ws in config.workspaces:
                m = metrics.get(clf, {}).get(mode, {}).get(ws, {})
                cells.append(f"{m['position_median_m']:.2f} m / {m['heading_median_deg']:.0f} "
                             f"deg / {m['within_pct']:.1f} %" if "within_pct" in m else "-")
            lines.append(f"| {CLASSIFIER_NAMES[clf]} | {mode} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines)


def load_rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def write_outputs(rows, extra, config, out, wall_s, version=None, timing=None, runner=None):
    """episodes.csv, config.json, metrics.json (results only), timing.json (seconds and what
    ran the jobs) and table1.md; returns the metrics."""
    os.makedirs(out, exist_ok=True)
    write_csv(os.path.join(out, "episodes.csv"), rows)
    metrics = summarise(rows)
    tests = paired_tests(rows)
    write_json(os.path.join(out, "config.json"), asdict(config))
    write_json(os.path.join(out, "metrics.json"), {"top1": metrics, "paired_tests": tests,
                                                   "jobs": extra,
                                                   "version": version or results_version()})
    write_json(os.path.join(out, "timing.json"), {"wall_seconds": wall_s, "runner": runner,
                                                  "jobs": timing or {}})
    n = config.n_test_episodes
    text = (f"# Table 1: top-1 localization accuracy (%)\n\n"
            f"Ours: {n} test episodes per cell, 95 % Wilson intervals in brackets; the paper's "
            f"figures (Habitat-Sim / HM3D) in parentheses. Planner trained for "
            f"{config.n_train_episodes} episodes, L = {config.n_cycles}, "
            f"{config.n_particles} particles. Wall time {wall_s / 60:.1f} min"
            + (f" (from the start of {pooled} runs pooled on one runner)"
               if (pooled := (timing or {}).get("pooled_runs", 1)) > 1 else "") + ".\n\n"
            + table_markdown(metrics, config) + "\n\n"
            "Paired on the same test episodes: top-1 difference in points and the exact "
            "McNemar p (fixed: the best fixed action on validation episodes).\n\n"
            + tests_markdown(tests, config) + "\n\n"
            "Metric pose estimate at the last viewpoint (the score-weighted mean position and "
            "circular mean heading of the particles of the top-1 class): median position "
            f"error / median heading error / episodes within {WITHIN_M:g} m and "
            f"{WITHIN_DEG:g} deg. The 90th percentiles are in metrics.json.\n\n"
            + pose_markdown(metrics, config) + "\n")
    write_text(os.path.join(out, "table1.md"), text)
    if extra.get("classifiers"):
        write_text(os.path.join(out, "single_view.md"), single_view_markdown(extra, config))
    if extra.get("improved_check"):
        write_text(os.path.join(out, "planner_check.md"), check_markdown(extra, config))
    return metrics


def check_markdown(extra, config):
    """The trained planner's check on validation episodes (never the test episodes): its
    top-1 beside the best fixed action's and random actions', and the paired McNemar p."""
    lines = ["# The trained planner on validation episodes", "",
             f"{config.n_check_episodes} validation episodes per cell (streams check_starts, "
             "check_episode: neither the test episodes nor those that chose the fixed "
             f"action); planner trained on {config.n_train_episodes} episodes that leave the "
             "best fixed action once after a random prefix. Top-1 (%) and the paired difference (points, exact "
             "McNemar p).", "",
             "| classifier | workspace | base action | trained | best fixed | random actions "
             "| trained - fixed | trained - random |", "|---|---|---|---|---|---|---|---|"]
    for r in extra["improved_check"]:
        top, p = r["check_top1"], r["check_p"]
        lines.append(
            f"| {CLASSIFIER_NAMES[r['classifier']]} | {r['workspace']} | "
            f"{r['base_action']} {TABLE1_ACTIONS[r['base_action']]} | {top['improved']:.1f} | "
            f"{top['fixed']:.1f} | {top['passive']:.1f} | "
            f"{top['improved'] - top['fixed']:+.1f} (p = {p['improved_vs_fixed']:.2g}) | "
            f"{top['improved'] - top['passive']:+.1f} (p = {p['improved_vs_passive']:.2g}) |")
    return "\n".join(lines) + "\n"


def single_view_markdown(extra, config):
    """The classifiers of a run on their single test views (``egoloc train``'s metrics):
    top-1 / top-5 per workspace and classifier, the histogram's top-1 as a share of the
    GCN's beside the paper's share (its single-view row), and the best fixed action chosen
    on validation episodes."""
    by = {(m["workspace"], m["classifier"]): m for m in extra["classifiers"]}
    both = set(config.classifiers) >= {"gcn", "histogram"}
    lines = ["| workspace | classes | training views | " + " | ".join(
        f"{c} top-1 / top-5 %" for c in config.classifiers)
        + (" | histogram / GCN top-1 | the paper's |" if both else " |"),
        "|---|---|---|" + "---|" * len(config.classifiers) + ("---|---|" if both else "")]
    for ws in config.workspaces:
        ms = [by.get((ws, c)) for c in config.classifiers]
        first = next(m for m in ms if m)
        cells = [f"{100 * m['top1']:.1f} / {100 * m['top5']:.1f}" if m else "-" for m in ms]
        ratio = ""
        if both:
            g, h = by.get((ws, "gcn")), by.get((ws, "histogram"))
            ratio = f" {h['top1'] / g['top1']:.2f} |" if g and h and g["top1"] else " - |"
            paper = ((PAPER["histogram", "single"][WORKSPACES.index(ws)],
                      PAPER["gcn", "single"][WORKSPACES.index(ws)]) if ws in WORKSPACES
                     else (None, None))
            ratio += (f" {paper[0] / paper[1]:.2f} ({paper[0]} / {paper[1]}) |"
                      if None not in paper else " N/A |")
        lines.append(f"| {ws} | {first['n_classes']} | {first['n_train']:,} | "
                     + " | ".join(cells) + " |" + ratio)
    fixed = extra.get("best_fixed") or []
    if fixed:
        lines += ["", "Best fixed action (index into the Table 1 action set), chosen on "
                  "validation episodes:", "",
                  "| workspace | classifier | action | validation top-1 % of each action |",
                  "|---|---|---|---|"]
        lines += [f"| {f['workspace']} | {f['classifier']} | {f['action']} | "
                  + " ".join(f"{v:.1f}" for v in f["val_top1"]) + " |" for f in fixed]
    return "\n".join(lines) + "\n"


SECONDS = ("train_seconds", "test_seconds")


def rebuild(out="runs/table1"):
    """Rewrite metrics.json, timing.json and table1.md of a finished run from its own files
    (config.json, episodes.csv, the job records in metrics.json and timing.json; a run made
    before timing.json kept its seconds in metrics.json); returns the metrics."""
    from egoloc.fileio import ArtifactError
    cfg = Table1Config.load(os.path.join(out, "config.json"))
    try:
        with open(os.path.join(out, "metrics.json")) as f:
            old = json.load(f)
        jobs = old["jobs"]
        if os.path.exists(os.path.join(out, "timing.json")):
            with open(os.path.join(out, "timing.json")) as f:
                timing = json.load(f)
        else:
            timing = {"wall_seconds": old["wall_seconds"], "runner": None, "jobs": {
                part: [{k: j.pop(k) for k in ("workspace", "classifier", *SECONDS) if k in j}
                       for j in records] for part, records in jobs.items()}}
            for part, records in jobs.items():
                for j, t in zip(records, timing["jobs"][part]):
                    j.update(workspace=t["workspace"], classifier=t["classifier"])
    except (ValueError, KeyError, TypeError) as e:
        raise ArtifactError(f"{out}/metrics.json is damaged or not Table 1's "
                            f"({type(e).__name__}); rerun `make reproduce`") from None
    metrics = write_outputs(load_rows(os.path.join(out, "episodes.csv")), jobs, cfg, out,
                            timing["wall_seconds"], old.get("version"), timing["jobs"],
                            timing["runner"])
    if "phases" in timing:
        _write_timing(out, timing["phases"])
    return metrics


def run(config=Table1Config(), out="runs/table1", data_root="data", runs_root="runs/train",
        force=False, runner=None, rebuild=True):
    """The whole experiment; returns the metrics and writes runs/table1/ (``run_many`` of one
    run). Every output folder is checked first: one holding results of other settings is
    refused unless ``force``."""
    return run_many([(config, out, data_root, runs_root)], force, runner, rebuild=rebuild)[0]


def run_many(plans, force=False, runner=None, written=None, rebuild=True):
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
    stops with ArtifactError instead."""
    from egoloc import classifiers, dataset, workspace
    from egoloc.jobs import Runner
    runner = runner or Runner()
    for ws in sorted({ws for config, *_ in plans for ws in config.workspaces}):
        if getattr(workspace.load(ws), "lattice", ()) is None:   # unknown names fail here
            raise ValueError(f"{ws} has no lattice in meta.json: episodes need one "
                             f"(docs/frames.md)")
    for config, out, data_root, runs_root in plans:
        claim_output(out, config, force, ignore=("workers",))  # runs before egoloc.jobs had it
        for ws in config.workspaces:
            for clf in config.classifiers:
                claim_output(classifiers.run_dir(ws, clf, root=runs_root),
                             _train_config(config, ws, clf), force)
    t0 = time.perf_counter()
    phases = {}
    checksums = {}                           # (data_root, dataset config) -> checksum
    for config, _, data_root, _ in plans:
        for ws in config.workspaces:
            dcfg = _train_config(config, ws, config.classifiers[0]).dataset_config()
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
        tcfg = _train_config(config, ws, clf)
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
                       if mode in plans[p][0].modes
                       and (plans[p][3], _train_config(plans[p][0], ws, clf)) == key]
                 for key in trainings}
    keys = sorted(trainings, key=lambda k: (k[1].classifier != "gcn", -k[1].n_train))
    t_round = time.perf_counter()
    done = runner.map(_training_job, [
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
        key = (runs_root, _train_config(config, ws, clf))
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
                                    time.perf_counter() - t0, len(plans), runner)
            if written is not None:
                written(p, metrics[p])

    t_round = time.perf_counter()
    runner.map(_test_job, [job for _, job in blocks], desc="test episodes", done=arrived,
               name=lambda j: f"({j[1]}, {j[2]}, {j[3]}, {j[4]}.. of {j[7]})")
    for (_, job), (_, cpu) in zip(blocks, runner.seconds):
        _add_phase(phases, "test episodes", job[1], cpu)
    phases["test episodes"]["wall_seconds"] = time.perf_counter() - t_round
    for p, (_, out, _, _) in enumerate(plans):   # the pool's phases, once all have run
        _write_timing(out, phases)
    return metrics


# what a row needs once its classifier is trained: a planner trained or built, a fixed action
# chosen
FOLLOWUPS = {"active": _planner_job, "lookahead": _lookahead_job, "fixed": _fixed_job,
             "improved": _improved_job}
FOLLOWUP_PHASE = {"active": "planners", "lookahead": "look-ahead build",
                  "fixed": "best fixed choice", "improved": "trained planner"}


def _training_job(classifier_args, followups):
    """``_classifier_job``, then each (mode, args) of ``followups`` (``FOLLOWUPS[mode]``);
    returns (the classifier's metrics, the followups' results, CPU seconds by "classifier"
    and by mode)."""
    c0 = time.process_time()
    metrics = _classifier_job(*classifier_args)
    cpu = {"classifier": time.process_time() - c0}
    results = []
    for mode, args in followups:
        c0 = time.process_time()
        results.append(FOLLOWUPS[mode](*args))
        cpu[mode] = cpu.get(mode, 0.0) + time.process_time() - c0
    return metrics, results, cpu


def _add_phase(phases, phase, ws, cpu_seconds, wall_seconds=None):
    """Add a job's CPU seconds (and a wall time) to ``phases[phase]`` of workspace ``ws``."""
    entry = phases.setdefault(phase, {})
    cpu = entry.setdefault("cpu_seconds", {})
    cpu[ws] = cpu.get(ws, 0.0) + cpu_seconds
    if wall_seconds is not None:
        entry["wall_seconds"] = entry.get("wall_seconds", 0.0) + wall_seconds


PHASES = ("datasets", "classifiers", "planners", "look-ahead build", "best fixed choice",
          "trained planner", "test episodes")
SHARED_ROUND = "classifiers and planners"    # one round of jobs: wall time of both together


def phases_markdown(phases, wall_s):
    """The phase table: CPU seconds per phase and preset (all threads of every job), the
    phases' wall times (classifiers and planners share one), and the whole run's."""
    names = sorted({ws for p in phases.values() for ws in p.get("cpu_seconds", {})})
    lines = ["| phase | " + " | ".join(names) + " | CPU s, all | wall s |",
             "|---|" + "---|" * (len(names) + 2)]
    for phase in PHASES:
        cpu = phases.get(phase, {}).get("cpu_seconds", {})
        shared = phase in ("classifiers", "planners", "look-ahead build", "best fixed choice",
                           "trained planner")
        wall = phases.get(SHARED_ROUND if shared else phase, {}).get("wall_seconds")
        wall_text = "" if wall is None else f"{wall:.0f}" + (f" ({SHARED_ROUND})" if shared
                                                             else "")
        lines.append(f"| {phase} | " + " | ".join(f"{cpu.get(ws, 0.0):.0f}" for ws in names)
                     + f" | {sum(cpu.values()):.0f} | {wall_text} |")
    lines.append("| **whole run** | " + " | " * len(names) + f" | **{wall_s:.0f}** |")
    return "\n".join(lines)


def _write_timing(out, phases):
    """The phase table into ``out``: timing.json's "phases" and timing.md, whose whole-run
    wall time is timing.json's (the run's, to its outputs)."""
    path = os.path.join(out, "timing.json")
    with open(path) as f:
        timing = json.load(f)
    write_json(path, {**timing, "phases": phases})
    write_text(os.path.join(out, "timing.md"),
               "# Where the time went\n\nCPU seconds of every job (all its threads) per phase "
               "and preset, and wall seconds per phase, from timing.json.\n\n"
               + phases_markdown(phases, timing["wall_seconds"]) + "\n")


def _write_run(plan, test_blocks, clf_metrics, planners, wall_s, pooled, runner):
    """The outputs of one run of ``run_many`` (of ``pooled`` runs) from its job results."""
    config, out, _, _ = plan
    timing = {"classifiers": [{k: m.pop(k) for k in ("workspace", "classifier",
                                                      "train_seconds", "reused") if k in m}
                              for m in clf_metrics],
              "planners": [r[1] for mode, r in planners if mode == "active"],
              "best_fixed": [r[1] for mode, r in planners if mode == "fixed"],
              "improved": [r[1] for mode, r in planners if mode == "improved"],
              "test_episodes_seconds": sum(seconds for _, seconds in test_blocks)}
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
    return write_outputs([r for rows, _ in test_blocks for r in rows], extra, config, out,
                         wall_s, timing={**timing, "pooled_runs": pooled},
                         runner=repr(runner))


def main(quick=False, runner=None, workspaces=WORKSPACES, out=None, force=False,
         rebuild=True):
    """``egoloc reproduce``: the full run into runs/table1/ (``quick``: the smoke version
    into runs/table1-quick/, classifiers in runs/train-quick/) on ``runner``; returns
    table1.md's text."""
    cfg = replace(Table1Config.quick() if quick else Table1Config(),
                  workspaces=tuple(workspaces))
    suffix = "-quick" if quick else ""
    out = out or "runs/table1" + suffix
    run(cfg, out=out, runs_root="runs/train" + suffix, force=force, runner=runner,
        rebuild=rebuild)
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
        robot = robot_of(cfg, ws_name, clf_name, runs_root)
    except FileNotFoundError as e:
        raise FileNotFoundError(f"{e} (or `make reproduce`, which trains everything)") from None
    _set_planner(robot, mode, cfg, table1_dir, ws_name, clf_name)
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
