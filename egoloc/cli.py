"""Command line: ``egoloc <command> ...`` (also ``python -m egoloc``)."""
from __future__ import annotations

import argparse
import sys

from egoloc.classifiers import NAMES as CLASSIFIERS
from egoloc.dataset import CLASSES, DatasetConfig
from egoloc.episode import MODES
from egoloc.experiments.longterm import LongtermConfig
from egoloc.experiments.policy_study import StudyConfig
from egoloc.experiments.table1 import Table1Config
from egoloc.experiments.train import TrainConfig

DATA, TRAINED, TABLE1 = "data", "runs/train", "runs/table1"   # default folders


def _count(text):
    """argparse type: an integer >= 0 (seeds, sizes)."""
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {value}")
    return value


def _field(parser, flag, cls, name, **kw):
    """An option for field ``name`` of config dataclass ``cls``, with its default."""
    default = getattr(cls, name)
    if isinstance(default, int) and not isinstance(default, bool) and "choices" not in kw:
        kw.setdefault("type", _count)
    parser.add_argument(flag, dest=name, default=default, **kw)


def _config(cls, args, *names):
    """``cls`` from the parsed values of its fields ``names``."""
    return cls(**{n: getattr(args, n) for n in names})


def cmd_workspace_show(args):
    from egoloc.experiments import demo
    return demo.show(args.name, args.output)


def cmd_render(args):
    from egoloc.experiments import demo
    return demo.render(args.name, args.pose, args.output, args.noise, args.rgb, args.seed)


def cmd_demo(args):
    from egoloc.experiments import demo
    return demo.main(args.output, args.seed)


def cmd_dataset(args):
    from egoloc import dataset
    return dataset.main(_config(DatasetConfig, args, "workspace", "n_train", "n_test", "seed",
                                "classes"), root=args.root)


def cmd_train(args):
    from egoloc.experiments import train
    return train.main(_config(TrainConfig, args, "workspace", "classifier", "classes", "n_train",
                              "n_test", "seed", "epochs"), root=args.runs, data_root=args.root)


def cmd_episode(args):
    from egoloc.experiments import table1
    return table1.episode(args.workspace, args.mode, args.classifier, args.seed, args.runs,
                          args.table1, args.viz)


def cmd_reproduce(args):
    from egoloc.experiments import table1
    return table1.main(args.quick, args.workers)


def cmd_longterm(args):
    from egoloc.experiments import longterm
    args.unstick = not args.no_unstick
    return longterm.main(_config(LongtermConfig, args, "workspace", "classifier",
                                 "n_train_episodes", "n_eval_episodes", "unstick", "seed"),
                         runs_root=args.runs)


def cmd_study(args):
    from egoloc.experiments import policy_study
    return policy_study.run(_config(StudyConfig, args, "workspace", "n_val_episodes",
                                    "n_train_episodes"), runs_root=args.runs,
                            table1_dir=args.table1)


def cmd_bench(args):
    from egoloc.experiments import bench
    return bench.main()


def build_parser():
    p = argparse.ArgumentParser(prog="egoloc", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    views = "training views", "test views"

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

    ds = sub.add_parser("dataset", help="perceived ego-maps of random poses -> data/WS/")
    ds.add_argument("workspace", metavar="name")
    _field(ds, "--train", DatasetConfig, "n_train", help=views[0])
    _field(ds, "--test", DatasetConfig, "n_test", help=views[1])
    _field(ds, "--seed", DatasetConfig, "seed")
    _field(ds, "--classes", DatasetConfig, "classes", choices=CLASSES)
    ds.add_argument("--root", default=DATA, help="dataset folder")
    ds.set_defaults(func=cmd_dataset)

    t = sub.add_parser("train", help="train a single-view place classifier -> runs/train/")
    t.add_argument("workspace", metavar="name")
    _field(t, "--classifier", TrainConfig, "classifier", choices=CLASSIFIERS)
    _field(t, "--classes", TrainConfig, "classes", choices=CLASSES)
    _field(t, "--train", TrainConfig, "n_train", help=views[0])
    _field(t, "--test", TrainConfig, "n_test", help=views[1])
    _field(t, "--epochs", TrainConfig, "epochs")
    _field(t, "--seed", TrainConfig, "seed")
    t.add_argument("--root", default=DATA, help="dataset folder")
    t.add_argument("--runs", default=TRAINED, help="output folder")
    t.set_defaults(func=cmd_train)

    ep = sub.add_parser("episode", help="run and draw one test episode")
    ep.add_argument("workspace", metavar="name")
    ep.add_argument("--mode", choices=MODES, default=MODES[0])
    ep.add_argument("--classifier", choices=CLASSIFIERS, default=CLASSIFIERS[0])
    ep.add_argument("--seed", type=_count, default=0, help="test-episode index (as in Table 1)")
    ep.add_argument("--viz", metavar="PNG", help="draw the episode (paper's Fig. 6)")
    ep.add_argument("--runs", default=TRAINED, help="trained classifiers")
    ep.add_argument("--table1", default=TABLE1, help="trained planners")
    ep.set_defaults(func=cmd_episode)

    rp = sub.add_parser("reproduce", help="the paper's Table 1 -> runs/table1/")
    rp.add_argument("--quick", action="store_true", help="smoke version (a few minutes)")
    _field(rp, "--workers", Table1Config, "workers", help="worker processes")
    rp.set_defaults(func=cmd_reproduce)

    lt = sub.add_parser("longterm", help="planner training on one continuous walk")
    lt.add_argument("workspace", metavar="name", nargs="?", default=LongtermConfig.workspace)
    _field(lt, "--classifier", LongtermConfig, "classifier", choices=CLASSIFIERS)
    _field(lt, "--train-episodes", LongtermConfig, "n_train_episodes")
    _field(lt, "--eval-episodes", LongtermConfig, "n_eval_episodes")
    lt.add_argument("--no-unstick", action="store_true", help="no dead-end escape")
    _field(lt, "--seed", LongtermConfig, "seed")
    lt.add_argument("--runs", default=TRAINED, help="trained classifiers")
    lt.set_defaults(func=cmd_longterm)

    st = sub.add_parser("study", help="why the planner helps (validation episodes) "
                                      "-> runs/policy_study/WS/")
    st.add_argument("workspace", metavar="name", nargs="?", default=StudyConfig.workspace)
    _field(st, "--val-episodes", StudyConfig, "n_val_episodes")
    _field(st, "--train-episodes", StudyConfig, "n_train_episodes")
    st.add_argument("--runs", default=TRAINED, help="trained classifiers")
    st.add_argument("--table1", default=TABLE1, help="Table 1's planners")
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
        print(args.func(args))
    except (ValueError, FileNotFoundError) as e:   # bad parameters or files
        print(f"egoloc {args.command}: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
