"""``egoloc longterm``: planner training during one continuous walk (the paper's §4 end).

Each episode starts where the previous one ended; the filter is re-initialised at every
episode start; L = 4 with the paper's nine long-term actions; the planner's own epsilon-greedy
policy explores for 10,000 training episodes, then 1,000 greedy evaluation episodes continue
the same walk (phase ``eval``, the planner frozen, as the paper evaluates). A second branch
continues the walk from the same end of training, the same random stream and planner, with
the planner greedy (epsilon 0) but still learning from the true rewards (phase
``eval_learning``): whether the training phase's top-1 owes to learning online. Dead ends: a
drive stopped by an obstacle within 5 cm counts as stuck; with ``unstick`` the next action
becomes a random turn in place (no teleporting). ``walk`` picks the walk's random stream
(start pose, noise, exploration) with the classifier unchanged.

Per phase (``walk_stats``): top-1 with a 95 % moving-block bootstrap interval (blocks of
``block`` consecutive episodes: successes along one walk are correlated), how many distinct
``cell_m`` cells the episodes started in, and the longest run of consecutive episodes that
started in one cell.

An evaluation start pose counts as visited when some training viewpoint lay within
``near_m`` metres and ``near_deg`` degrees of it (the paper: "coordinates that the robot had
experienced"); the split by place class (was the start pose's class ever the robot's class
during training?) is reported too, though the walk visits most classes.
"""
from __future__ import annotations

import copy
import os
import time
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from egoloc.experiments import train
from egoloc import locks
from egoloc.experiments.common import claim_output, make_robot, pose_error_stats, stream
from egoloc.fileio import write_csv, write_json, write_text
from egoloc.workspace.motion import angle_gap

PACE_EPISODES = 50    # the walk says how long it will take after this many episodes
PAPER = {"top1": 69.2, "top1_visited": 78.2, "top1_not_visited": 65.1, "distance_m": 4598.3}


@dataclass(frozen=True)
class LongtermConfig:
    workspace: str = "ws801"
    classifier: str = "gcn"
    n_train_episodes: int = 10_000
    n_eval_episodes: int = 1_000
    n_particles: int = 10_000
    n_cycles: int = 4
    unstick: bool = True
    near_m: float = 0.5
    near_deg: float = 30.0
    seed: int = 0
    walk: int = 0          # the walk's random stream (the classifier is the seed's)
    cell_m: float = 0.5    # cells of walk_stats (m)
    block: int = 50        # episodes per bootstrap block

    def __post_init__(self):
        if self.n_train_episodes < 1 or self.n_eval_episodes < 1:
            raise ValueError(f"need >= 1 training and evaluation episode, got "
                             f"{self.n_train_episodes} / {self.n_eval_episodes}")


def default_out(cfg):
    """runs/longterm/WS/, or runs/longterm/WS-no-unstick/ for a walk without the escape."""
    from egoloc.workspace.frames import key
    return os.path.join("runs", "longterm", key(cfg.workspace) + ("" if cfg.unstick
                                                                   else "-no-unstick")
                        + (f"-walk{cfg.walk}" if cfg.walk else ""))


def walk_stats(rows, cell_m, block, seed=0, n_boot=2000):
    """Of consecutive episodes ``rows`` (success, start_x, start_y): top-1 (%), its 95 %
    moving-block bootstrap interval (blocks of ``block`` episodes, at most a quarter of
    them, ``n_boot`` resamples from
    stream "bootstrap"), the number of distinct ``cell_m`` cells they started in and the
    longest run of consecutive episodes started in one cell."""
    success = np.array([float(r["success"]) for r in rows])
    cells = np.floor(np.array([[float(r["start_x"]), float(r["start_y"])] for r in rows])
                     / cell_m).astype(np.int64)
    longest = run = 1
    for a, b in zip(cells, cells[1:]):
        run = run + 1 if (a == b).all() else 1
        longest = max(longest, run)
    n = len(success)
    b = min(block, max(1, n // 4))       # at least four blocks' worth of windows
    sums = np.concatenate([[0.0], np.cumsum(success)])
    block_means = (sums[b:] - sums[:-b]) / b              # every window of b episodes
    draws = stream(seed, "bootstrap").integers(0, len(block_means), (n_boot, -(-n // b)))
    boot = 100.0 * block_means[draws].mean(axis=1)
    return {"top1": 100.0 * float(success.mean()), "n": n,
            "top1_lo": float(np.percentile(boot, 2.5)), "top1_hi": float(np.percentile(boot, 97.5)),
            "distinct_cells": len({tuple(c) for c in cells}), "longest_stay": longest}


@locks.scope()
def run(cfg=LongtermConfig(), out=None, runs_root="runs/train", progress=True, force=False,
        trace=False):
    """The walk; writes metrics.json, episodes.csv, viewpoints.csv (every viewpoint: episode,
    x, y, theta) and path.png into ``out`` (by default ``default_out(cfg)``), which must not
    hold a walk of other settings unless ``force``; with ``trace`` also the per-viewpoint
    trace of ``egoloc.experiments.parting``."""
    from egoloc import viz, workspace
    from egoloc.episode import LONGTERM_ACTIONS, STUCK_M

    out = out or default_out(cfg)
    workspace.load(cfg.workspace)              # an unknown one fails before any folder is made
    claim_output(out, cfg, force)
    train.ensure(cfg.workspace, cfg.classifier, cfg.seed, runs_root)   # a fresh clone trains
    robot = make_robot(cfg.workspace, cfg.classifier, LONGTERM_ACTIONS, cfg.n_particles,
                       cfg.n_cycles, cfg.seed, runs_root, unstick=cfg.unstick)
    ws, places = robot.ws, robot.places
    if trace:
        from egoloc.experiments.parting import Tracer
        robot.trace = Tracer()
    rng = stream(cfg.seed, "longterm", cfg.walk)
    pose = ws.sample_free_poses(1, rng)[0]
    visited = np.zeros(places.n_classes, bool)
    seen, tree = [], None                      # training viewpoints (x, y, theta)
    rows, path, viewpoints = [], [pose[:2]], []
    t0 = time.perf_counter()
    n_total = cfg.n_train_episodes + 2 * cfg.n_eval_episodes
    bar = tqdm(total=n_total, desc=f"longterm {cfg.workspace}", disable=not progress)
    # (phase, episodes, the planner learns); eval_learning restarts from the end of training
    phases = (("train", cfg.n_train_episodes, True), ("eval", cfg.n_eval_episodes, False),
              ("eval_learning", cfg.n_eval_episodes, True))
    for phase, n_episodes, learn in phases:
        if phase == "eval":
            seen = np.array(seen)
            tree = cKDTree(seen[:, :2])
            branch = (copy.deepcopy(robot.planner), copy.deepcopy(rng), pose.copy(),
                      robot.blocked)
        elif phase == "eval_learning":
            robot.planner, rng, pose, robot.blocked = branch
        training = phase == "train"
        for j in range(n_episodes):
            i = len(rows)                      # the row's number
            index = j if training else cfg.n_train_episodes + j   # the planner's episode
            if i == PACE_EPISODES and progress:
                pace = (time.perf_counter() - t0) / i
                bar.write(f"longterm {cfg.workspace}: {n_total} episodes on one walk into "
                          f"{out}/; at the pace of the first {i}, about "
                          f"{pace * n_total / 60:.0f} min in all")
            start_class = int(places.classify(pose)[0])
            near = "" if training else int(_experienced(pose, seen, tree, cfg))
            res = robot.episode(pose, "active", rng, episode_index=index, learn=learn,
                                continue_walk=True, greedy=not training)
            if trace:
                robot.trace.add_cycles(i, res.cycles)
            if training:
                for c in res.cycles:
                    visited[c.true_class] = True
                    seen.append(c.pose)
            moves = res.cycles[:-1]
            rows.append({"episode": i, "phase": phase,
                         "success": int(res.success), "start_class": start_class,
                         "start_visited": near,
                         "start_class_visited": int(visited[start_class]) if not training
                         else "",
                         "distance_m": round(sum(c.forward for c in moves), 4),
                         "collisions": sum(c.collided for c in moves),
                         "stuck": sum(c.collided and c.forward < STUCK_M for c in moves),
                         "stuck_escapes": sum(c.unstuck for c in moves),
                         "start_x": round(float(res.cycles[0].pose[0]), 3),
                         "start_y": round(float(res.cycles[0].pose[1]), 3),
                         "start_theta": round(float(res.cycles[0].pose[2]), 4),
                         "x": round(float(res.cycles[-1].pose[0]), 3),
                         "y": round(float(res.cycles[-1].pose[1]), 3),
                         "theta": round(float(res.cycles[-1].pose[2]), 4),
                         "position_error_m": round(res.cycles[-1].position_error, 4),
                         "heading_error_deg": round(res.cycles[-1].heading_error, 3)})
            if phase != "eval_learning":
                path += [c.pose[:2] for c in res.cycles[1:]]
            viewpoints += [{"episode": i, "x": float(c.pose[0]), "y": float(c.pose[1]),
                            "theta": float(c.pose[2])} for c in res.cycles]
            pose = res.cycles[-1].pose
            bar.update()
    bar.close()
    wall = time.perf_counter() - t0
    trained = [r for r in rows if r["phase"] == "train"]
    ev = [r for r in rows if r["phase"] == "eval"]
    ev_learning = [r for r in rows if r["phase"] == "eval_learning"]
    pct = lambda rs: 100.0 * float(np.mean([r["success"] for r in rs])) if rs else None
    metrics = {
        "top1": pct(ev),
        "top1_visited": pct([r for r in ev if r["start_visited"] == 1]),
        "top1_not_visited": pct([r for r in ev if r["start_visited"] == 0]),
        "n_eval_visited": sum(r["start_visited"] == 1 for r in ev),
        "n_eval_not_visited": sum(r["start_visited"] == 0 for r in ev),
        "distance_m": float(sum(r["distance_m"] for r in trained)),
        "train_top1_last_1000": pct(trained[-1000:]),
        "collisions_per_episode": float(np.mean([r["collisions"] for r in rows])),
        "stuck_per_episode": float(np.mean([r["stuck"] for r in rows])),
        "stuck_escapes": int(sum(r["stuck_escapes"] for r in rows)),
        "episodes_without_motion": int(sum(r["distance_m"] < 0.05 for r in rows)),
        "classes_visited": int(visited.sum()), "n_classes": places.n_classes,
        "eval_starts_in_visited_classes": sum(r["start_class_visited"] == 1 for r in ev),
        "top1_class_visited": pct([r for r in ev if r["start_class_visited"] == 1]),
        "top1_class_not_visited": pct([r for r in ev if r["start_class_visited"] == 0]),
        "phases": {name: walk_stats(part, cfg.cell_m, cfg.block, cfg.seed) for name, part in
                   (("train_last_1000", trained[-1000:]), ("eval", ev),
                    ("eval_learning", ev_learning))},
        "wall_seconds": wall, "paper": PAPER,
        "pose_error": pose_error_stats([r["position_error_m"] for r in ev],
                                       [r["heading_error_deg"] for r in ev]),
    }
    os.makedirs(out, exist_ok=True)
    write_json(os.path.join(out, "config.json"), asdict(cfg))
    write_json(os.path.join(out, "metrics.json"), metrics)
    write_csv(os.path.join(out, "episodes.csv"), rows)
    write_csv(os.path.join(out, "viewpoints.csv"), viewpoints)
    _plot_path(viz, ws, np.array(path), cfg, os.path.join(out, "path.png"))
    write_text(os.path.join(out, "longterm.md"), markdown(metrics, cfg))
    if trace:
        robot.trace.save(out)
    return metrics


def markdown(m, cfg):
    """The walk's figures beside the paper's, README-ready."""
    f = lambda v: "n/a" if v is None else f"{v:.1f}"
    rows = [("evaluation top-1 %", f(m["top1"]), PAPER["top1"]),
            ("  from experienced starts", f"{f(m['top1_visited'])} ({m['n_eval_visited']})",
             PAPER["top1_visited"]),
            ("  from other starts", f"{f(m['top1_not_visited'])} ({m['n_eval_not_visited']})",
             PAPER["top1_not_visited"]),
            ("training top-1 %, last 1,000 episodes", f(m["train_top1_last_1000"]), ""),
            ("distance walked in training (m)", f"{m['distance_m']:.1f}", PAPER["distance_m"]),
            ("place classes visited", f"{m['classes_visited']} of {m['n_classes']}", ""),
            ("collisions / stuck per episode (every phase)",
             f"{m['collisions_per_episode']:.2f} / {m['stuck_per_episode']:.2f}", ""),
            ("median position / heading error", f"{m['pose_error']['position_median_m']:.2f} m"
             f" / {m['pose_error']['heading_median_deg']:.0f} deg", "")]
    names = {"train_last_1000": "training, last 1,000 (learning, epsilon-greedy)",
             "eval": "evaluation, frozen greedy planner",
             "eval_learning": "evaluation branch, greedy and still learning"}
    gap = "\n".join(
        f"| {names[k]} | {p['top1']:.1f} [{p['top1_lo']:.1f}, {p['top1_hi']:.1f}] | {p['n']} | "
        f"{p['distinct_cells']} | {p['longest_stay']} |" for k, p in m["phases"].items())
    return (f"# Long-term walk on {cfg.workspace}, walk {cfg.walk}: {cfg.n_train_episodes} "
            f"training and {cfg.n_eval_episodes} evaluation episodes (wall "
            f"{m['wall_seconds'] / 60:.1f} min)"
            "\n\nExperienced start: a training viewpoint within "
            f"{cfg.near_m:g} m and {cfg.near_deg:g} deg (episodes in parentheses).\n\n"
            "| | ours | paper |\n|---|---|---|\n"
            + "\n".join(f"| {a} | {b} | {c} |" for a, b, c in rows) + "\n\n"
            f"The train/evaluation gap: top-1 (%) with a 95 % moving-block bootstrap interval "
            f"(blocks of {cfg.block} episodes), episodes, distinct {cfg.cell_m:g} m cells the "
            "episodes started in, and the longest run of consecutive episodes started in "
            "one cell.\n\n| phase | top-1 % | episodes | distinct cells | longest stay |\n"
            "|---|---|---|---|---|\n" + gap + "\n")


def walks(dirs, out="runs/longterm/walks.md"):
    """One table of several finished walks (their folders ``dirs``): per walk its training,
    frozen and learning evaluation top-1 with their bootstrap intervals, training minus
    frozen evaluation, learning minus frozen evaluation (points), the distance walked in
    training and the frozen evaluation's distinct start cells; with two walks or more, their
    distribution (``walks_summary``). Writes ``out``; returns it."""
    import json
    from egoloc.fileio import ArtifactError
    per_walk = {"evaluation, frozen (%)": [], "training - frozen (points)": [],
                "learning - frozen (points)": [], "distance walked in training (m)": []}
    lines = ["| walk | training, last 1,000 | evaluation, frozen | evaluation, still learning "
             "| training - frozen | learning - frozen | distance walked in training (m) | "
             "evaluation start cells (frozen) |", "|---|---|---|---|---|---|---|---|"]
    for folder in dirs:
        try:
            with open(os.path.join(folder, "metrics.json")) as f:
                m = json.load(f)
            with open(os.path.join(folder, "config.json")) as f:
                walk = json.load(f).get("walk", 0)
            tr, ev, el = (m["phases"][k] for k in ("train_last_1000", "eval", "eval_learning"))
        except (OSError, ValueError, KeyError) as e:
            raise ArtifactError(f"{folder} holds no finished walk of this version "
                                f"({type(e).__name__}); run `egoloc longterm WS [--walk N] --out "
                                f"{folder}` first") from None
        band = lambda p: f"{p['top1']:.1f} [{p['top1_lo']:.1f}, {p['top1_hi']:.1f}]"
        lines.append(f"| {walk} | {band(tr)} | {band(ev)} | {band(el)} | "
                     f"{tr['top1'] - ev['top1']:+.1f} | {el['top1'] - ev['top1']:+.1f} | "
                     f"{m['distance_m']:.1f} | {ev['distinct_cells']} |")
        for name, value in zip(per_walk, (ev["top1"], tr["top1"] - ev["top1"],
                                          el["top1"] - ev["top1"], m["distance_m"])):
            per_walk[name].append(value)
    text = ("# Long walks: the train/evaluation gap per walk\n\nTop-1 (%) with 95 % "
            "moving-block bootstrap intervals; differences in points.\n\n"
            + "\n".join(lines) + "\n")
    if len(dirs) >= 2:
        text += "\n" + walks_summary(per_walk)
    write_text(out, text)
    return text


def walks_summary(per_walk):
    """The distribution over walks of each figure ({name: one value per walk}): mean with
    the 95 % Student-t interval of the mean (walks are independent streams), standard
    deviation, least and greatest walk."""
    from scipy import stats
    n = len(next(iter(per_walk.values())))
    lines = [f"Over the {n} walks: mean with the 95 % interval of the mean (Student t), "
             "standard deviation, least and greatest walk.", "",
             "| figure | mean [95 % interval] | sd | least | greatest |", "|---|---|---|---|---|"]
    for name, values in per_walk.items():
        v = np.asarray(values, float)
        sd = float(v.std(ddof=1))
        half = float(stats.t.ppf(0.975, n - 1)) * sd / np.sqrt(n)
        lines.append(f"| {name} | {v.mean():.1f} [{v.mean() - half:.1f}, {v.mean() + half:.1f}] "
                     f"| {sd:.1f} | {v.min():.1f} | {v.max():.1f} |")
    return "\n".join(lines) + "\n"


def main(cfg, runs_root="runs/train", out=None, force=False, trace=False):
    """``egoloc longterm``: ``run``, then one line of its figures beside the paper's."""
    out = out or default_out(cfg)
    m, p = run(cfg, out, runs_root=runs_root, force=force, trace=trace), PAPER
    f = lambda v: "n/a" if v is None else f"{v:.1f}"
    return (f"{cfg.workspace} long-term walk: top-1 {f(m['top1'])} (paper {p['top1']}), visited "
            f"{f(m['top1_visited'])} (paper {p['top1_visited']}), not visited "
            f"{f(m['top1_not_visited'])} (paper {p['top1_not_visited']}) "
            f"[by class: visited {f(m['top1_class_visited'])}, not visited "
            f"{f(m['top1_class_not_visited'])}], distance {m['distance_m']:.1f} m "
            f"(paper {p['distance_m']}); pose at the last viewpoint: median "
            f"{m['pose_error']['position_median_m']:.2f} m, "
            f"{m['pose_error']['heading_median_deg']:.0f} deg -> {out}/")


def _experienced(pose, seen, tree, cfg):
    """True when a training viewpoint lies within near_m and near_deg of ``pose``."""
    idx = tree.query_ball_point(pose[:2], cfg.near_m)
    if not idx:
        return False
    return bool((angle_gap(seen[idx, 2], pose[2]) <= np.radians(cfg.near_deg)).any())


def _plot_path(viz, ws, path, cfg, file):
    x0, y0, x1, y1 = ws.extent
    fig, ax = viz.plt.subplots(figsize=(2 + 0.5 * (x1 - x0), 1 + 0.5 * (y1 - y0)))
    viz.draw_map(ax, ws, rooms=False)
    episode = np.maximum(np.arange(len(path)) - 1, 0) // max(cfg.n_cycles - 1, 1)
    seg = viz.matplotlib.collections.LineCollection(
        np.stack([path[:-1], path[1:]], axis=1), array=episode[1:], cmap="viridis", lw=0.4,
        alpha=0.6)
    ax.add_collection(seg)
    fig.colorbar(seg, ax=ax, label="episode")
    ax.set_title(f"{ws.name}: long-term walk, {episode[-1] + 1} episodes")
    viz.save(fig, file)
