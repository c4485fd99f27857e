"""Command line: ``egoloc <command> ...`` (also ``python -m egoloc``)."""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit status 2."""


def _workspace(name):
    from egoloc import workspace
    try:
        return workspace.load(name)
    except ValueError as e:
        raise UsageError(str(e)) from None


def cmd_workspace_show(args):
    from egoloc import viz
    ws = _workspace(args.name)
    viz.map_figure(ws, args.output)
    print(f"wrote {args.output}")


def cmd_render(args):
    from egoloc import viz
    from egoloc.workspace import SegmentationNoise
    ws = _workspace(args.name)
    x, y, deg = args.pose
    if not ws.is_free(x, y):
        x0, y0, x1, y1 = ws.extent
        raise UsageError(f"pose ({x}, {y}) is not in free space of {ws.name} (the robot, radius "
                         f"0.1 m, must fit on the floor inside x {x0:g}..{x1:g}, y {y0:g}..{y1:g} "
                         f"m, clear of walls and furniture; see `egoloc workspace show`)")
    if args.noise < 0 or not np.isfinite(args.noise):
        raise UsageError(f"--noise must be a level >= 0 (0 = clean, 1 = PSPNet-like), got {args.noise}")
    theta = np.radians(deg)
    if args.rgb:
        image = ws.render_rgb(x, y, theta)
    else:
        clean, ids = ws.render_with_ids(x, y, theta)
        image = SegmentationNoise(args.noise)(clean, np.random.default_rng(args.seed), ids)
    title = f"{ws.name} pose ({x:g}, {y:g}, {deg:g} deg)" + (f", noise {args.noise:g}" if args.noise else "")
    viz.view_figure(image, args.output, title=title)
    print(f"wrote {args.output}")


def cmd_demo(args):
    """Maps of the five presets and a few clean / perceived views of each."""
    from egoloc import viz, workspace
    from egoloc.workspace import SegmentationNoise
    os.makedirs(args.output, exist_ok=True)
    for name in workspace.PRESETS:
        ws = workspace.load(name)
        poses = ws.sample_free_poses(3, np.random.default_rng(args.seed))
        viz.map_figure(ws, os.path.join(args.output, f"{name}_map.png"), poses)
        noise, rng = SegmentationNoise(), np.random.default_rng(args.seed)
        for i, p in enumerate(poses):
            clean, ids = ws.render_with_ids(*p)
            viz.views_figure([ws.render_rgb(*p), clean, noise(clean, rng, ids)],
                             ["rgb (for people)", "clean labels", "perceived (default noise)"],
                             os.path.join(args.output, f"{name}_view{i}.png"),
                             title=f"{name} pose ({p[0]:.2f}, {p[1]:.2f}, {np.degrees(p[2]):.0f} deg)")
        print(f"{name}: {len(ws.boxes)} boxes, map and {len(poses)} views in {args.output}/")


def cmd_dataset(args):
    from egoloc import dataset
    cfg = _config(dataset.DatasetConfig, workspace=args.name, n_train=args.train,
                  n_test=args.test, seed=args.seed, classes=args.classes)
    _workspace(args.name)
    path = dataset.path_for(cfg, args.root)
    reused = os.path.exists(path)
    try:
        ds = dataset.get(cfg, root=args.root)
    except dataset.DatasetError as e:
        raise UsageError(str(e)) from None
    nodes = np.mean([m.n_nodes for m in ds.train.maps])
    print(f"{'reused' if reused else 'wrote'} {path}: {len(ds.train)} train / {len(ds.test)} "
          f"test views, {ds.places.n_classes} {cfg.classes} classes, {nodes:.1f} nodes per map")


def cmd_train(args):
    from egoloc import dataset
    from egoloc.experiments import train
    _workspace(args.name)
    cfg = _config(train.TrainConfig, workspace=args.name, classifier=args.classifier,
                  classes=args.classes, n_train=args.train, n_test=args.test, seed=args.seed,
                  epochs=args.epochs)
    try:
        m = train.run(cfg, root=args.runs, data_root=args.root)
    except dataset.DatasetError as e:
        raise UsageError(str(e)) from None
    print(f"{m['workspace']} {m['classifier']} ({m['classes']}, K={m['n_classes']}): "
          f"top-1 {m['top1']:.3f}  top-5 {m['top5']:.3f}  chance {m['chance']:.4f}  "
          f"-> {train.run_dir(cfg.workspace, cfg.classifier, cfg.classes, args.runs)}/")


def cmd_episode(args):
    """One test episode of Table 1 (``--seed`` = its index), printed and optionally drawn."""
    from egoloc import viz
    from egoloc.episode import TABLE1_ACTIONS
    from egoloc.experiments import make_robot, table1
    from egoloc.planner import NNQPlanner
    _workspace(args.name)
    if args.seed < 0:
        raise UsageError(f"--seed must be a test-episode index >= 0, got {args.seed}")
    cfg = table1.Table1Config()
    saved = os.path.join(args.table1, "config.json")
    if os.path.exists(saved):          # replay with the parameters of the Table 1 run
        import json
        fields = json.load(open(saved))
        cfg = table1.Table1Config(**{k: tuple(v) if isinstance(v, list) else v
                                     for k, v in fields.items()})
    try:
        robot = make_robot(args.name, args.classifier, TABLE1_ACTIONS, cfg.n_particles,
                           cfg.n_cycles, cfg.seed, args.runs)
    except FileNotFoundError as e:
        raise UsageError(f"{e} (or `make reproduce`, which trains everything)") from None
    if args.mode == "active":
        path = table1.planner_path(args.table1, args.name, args.classifier)
        if not os.path.exists(path):
            raise UsageError(f"no trained planner at {path}; run `make reproduce` first")
        robot.planner = NNQPlanner.load(path)
    ws, places = robot.ws, robot.places
    start, rng = table1.test_episode(ws, cfg, args.seed)
    res = robot.episode(start, args.mode, rng, record=True)
    print(f"{ws.name} {args.mode} {args.classifier}, test episode {args.seed}:")
    for t, c in enumerate(res.cycles):
        act = TABLE1_ACTIONS[c.action] if c.action >= 0 else None
        print(f"  t={t + 1} pose ({c.pose[0]:6.2f}, {c.pose[1]:6.2f}, {np.degrees(c.pose[2]):6.1f} deg)"
              f"  true class {c.true_class:4d}  top-1 {c.top1:4d} "
              f"{'correct' if c.top1 == c.true_class else 'wrong  '}"
              + (f"  action (r {act[0]:g} deg, f {act[1]:g} m)" if act else ""))
    print(f"  reward {res.reward:+.0f}")
    if args.viz:
        viz.episode_figure(ws, places, res, TABLE1_ACTIONS, args.viz,
                           title=f"{ws.name} {args.mode} {args.classifier} episode {args.seed}: "
                                 f"{'success' if res.success else 'failure'}")
        print(f"wrote {args.viz}")


def cmd_longterm(args):
    from egoloc.experiments import longterm
    _workspace(args.name)
    cfg = longterm.LongtermConfig(args.name, args.classifier, args.train_episodes,
                                  args.eval_episodes, unstick=not args.no_unstick,
                                  seed=args.seed)
    try:
        m = longterm.run(cfg, runs_root=args.runs)
    except FileNotFoundError as e:
        raise UsageError(str(e)) from None
    p = longterm.PAPER
    f = lambda v: "n/a" if v is None else f"{v:.1f}"
    print(f"{args.name} long-term walk: top-1 {f(m['top1'])} (paper {p['top1']}), visited "
          f"{f(m['top1_visited'])} (paper {p['top1_visited']}), not visited "
          f"{f(m['top1_not_visited'])} (paper {p['top1_not_visited']}) "
          f"[by class: visited {f(m['top1_class_visited'])}, not visited "
          f"{f(m['top1_class_not_visited'])}], distance {m['distance_m']:.1f} m "
          f"(paper {p['distance_m']}) -> {longterm.default_out(cfg)}/")


def cmd_study(args):
    from egoloc.experiments import policy_study, table1
    _workspace(args.name)
    for clf in ("gcn", "histogram"):
        if not os.path.exists(table1.planner_path(args.table1, args.name, clf)):
            raise UsageError(f"no Table 1 planner for {args.name} {clf} under {args.table1}; "
                             f"run `make reproduce` first")
    cfg = _config(policy_study.StudyConfig, workspace=args.name,
                  n_val_episodes=args.val_episodes, n_train_episodes=args.train_episodes)
    print(policy_study.run(cfg, runs_root=args.runs, table1_dir=args.table1))


def cmd_bench(args):
    from egoloc.experiments import bench
    bench.main()


def cmd_reproduce(args):
    from egoloc.experiments import table1
    table1.main((["--quick"] if args.quick else []) + ["--workers", str(args.workers)])


def _config(cls, **kw):
    """A config dataclass from CLI values; a bad value becomes a one-line usage error."""
    try:
        return cls(**kw)
    except ValueError as e:
        raise UsageError(str(e)) from None


def _count(text):
    """argparse type: an integer >= 0 (seeds, sizes)."""
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {value}")
    return value


def build_parser():
    p = argparse.ArgumentParser(prog="egoloc", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    ws = sub.add_parser("workspace", help="inspect workspaces")
    ws_sub = ws.add_subparsers(dest="what", required=True)
    show = ws_sub.add_parser("show", help="bird's-eye map with the 2 m grid")
    show.add_argument("name")
    show.add_argument("-o", "--output", default="map.png")
    show.set_defaults(func=cmd_workspace_show)

    r = sub.add_parser("render", help="render the semantic view of a pose")
    r.add_argument("name")
    r.add_argument("--pose", nargs=3, type=float, required=True, metavar=("X", "Y", "DEG"))
    r.add_argument("-o", "--output", default="view.png")
    r.add_argument("--noise", type=float, default=0.0, help="segmentation noise level (1 = default)")
    r.add_argument("--rgb", action="store_true", help="shaded colour picture instead of labels")
    r.add_argument("--seed", type=_count, default=0)
    r.set_defaults(func=cmd_render)

    from egoloc.dataset import DatasetConfig
    ds = sub.add_parser("dataset", help="perceived ego-maps of random poses -> data/WS/")
    ds.add_argument("name")
    ds.add_argument("--train", type=_count, default=DatasetConfig.n_train, help="training views")
    ds.add_argument("--test", type=_count, default=DatasetConfig.n_test, help="test views")
    ds.add_argument("--seed", type=_count, default=0)
    ds.add_argument("--classes", choices=("grid", "kmeans"), default="grid")
    ds.add_argument("--root", default="data", help="dataset folder")
    ds.set_defaults(func=cmd_dataset)

    t = sub.add_parser("train", help="train a single-view place classifier -> runs/train/")
    t.add_argument("name")
    t.add_argument("--classifier", choices=("gcn", "histogram"), default="gcn")
    t.add_argument("--classes", choices=("grid", "kmeans"), default="grid")
    t.add_argument("--train", type=_count, default=DatasetConfig.n_train, help="training views")
    t.add_argument("--test", type=_count, default=DatasetConfig.n_test, help="test views")
    t.add_argument("--epochs", type=_count, default=5)
    t.add_argument("--seed", type=_count, default=0)
    t.add_argument("--root", default="data", help="dataset folder")
    t.add_argument("--runs", default="runs/train", help="output folder")
    t.set_defaults(func=cmd_train)

    ep = sub.add_parser("episode", help="run and draw one test episode")
    ep.add_argument("name")
    ep.add_argument("--mode", choices=("active", "passive", "single"), default="active")
    ep.add_argument("--classifier", choices=("gcn", "histogram"), default="gcn")
    ep.add_argument("--seed", type=_count, default=0, help="test-episode index (as in Table 1)")
    ep.add_argument("--viz", metavar="PNG", help="draw the episode (paper's Fig. 6)")
    ep.add_argument("--runs", default="runs/train", help="trained classifiers")
    ep.add_argument("--table1", default="runs/table1", help="trained planners")
    ep.set_defaults(func=cmd_episode)

    rp = sub.add_parser("reproduce", help="the paper's Table 1 -> runs/table1/")
    rp.add_argument("--quick", action="store_true", help="smoke version (a few minutes)")
    rp.add_argument("--workers", type=_count, default=2, help="worker processes")
    rp.set_defaults(func=cmd_reproduce)

    lt = sub.add_parser("longterm", help="planner training on one continuous walk")
    lt.add_argument("name", nargs="?", default="ws801")
    lt.add_argument("--classifier", choices=("gcn", "histogram"), default="gcn")
    lt.add_argument("--train-episodes", type=_count, default=10_000)
    lt.add_argument("--eval-episodes", type=_count, default=1_000)
    lt.add_argument("--no-unstick", action="store_true", help="no dead-end escape")
    lt.add_argument("--seed", type=_count, default=0)
    lt.add_argument("--runs", default="runs/train", help="trained classifiers")
    lt.set_defaults(func=cmd_longterm)

    st = sub.add_parser("study", help="why the planner helps (validation episodes) "
                                      "-> runs/policy_study/WS/")
    st.add_argument("name", nargs="?", default="ws806")
    st.add_argument("--val-episodes", type=_count, default=1_000)
    st.add_argument("--train-episodes", type=_count, default=10_000)
    st.add_argument("--runs", default="runs/train", help="trained classifiers")
    st.add_argument("--table1", default="runs/table1", help="Table 1's planners")
    st.set_defaults(func=cmd_study)

    b = sub.add_parser("bench", help="component benchmarks -> runs/bench/")
    b.set_defaults(func=cmd_bench)

    d = sub.add_parser("demo", help="maps and views of the five presets")
    d.add_argument("-o", "--output", default="runs/demo")
    d.add_argument("--seed", type=_count, default=0)
    d.set_defaults(func=cmd_demo)
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except (UsageError, ValueError, FileNotFoundError) as e:   # bad parameters or files
        print(f"egoloc {args.command}: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
