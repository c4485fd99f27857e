"""Command line: ``egoloc <command> ...`` (also ``python -m egoloc``).

Every failure to read or write a file, every damaged input and every bad parameter is one line
on stderr and exit status 2 (``--debug`` shows the traceback); Ctrl-C is one line and 130.
Sizes, seeds and noise levels have upper bounds (``LIMITS``), checked when the arguments are
parsed, before any work.
"""
from __future__ import annotations

import argparse
import math
import sys

from egoloc.classifiers import NAMES as CLASSIFIERS
from egoloc.dataset import TRAIN_VIEWS_PER_CLASS, CLASSES, DatasetConfig
from egoloc.experiments.longterm import LongtermConfig
from egoloc.experiments.headroom import KNOWS as HEADROOM_KNOWS, HeadroomConfig
from egoloc.experiments.policy_study import StudyConfig
from egoloc.experiments.table1 import MODES, Table1Config
from egoloc.jobs import JobError
from egoloc.experiments.train import TrainConfig
from egoloc.fileio import check_output, check_output_dir
from egoloc.jobs import MAX_JOBS

DATA, TRAINED, TABLE1 = "data", "runs/train", "runs/table1"   # default folders
# (lowest, highest) value of each kind of integer option; a seed seeds a generator and is
# never a loop count, an episode index is checked against the run it replays
LIMITS = {"views": (1, 1_000_000), "episodes": (1, 1_000_000), "seed": (0, 2 ** 32 - 1),
          "epochs": (1, 1000), "jobs": (1, MAX_JOBS), "index": (0, 999_999), "rounds": (1, 20),
          "rollouts": (1, 1000), "margin": (0, 999)}
KIND = {"n_train": "views", "n_test": "views", "n_train_episodes": "episodes",
        "n_eval_episodes": "episodes", "n_val_episodes": "episodes", "seed": "seed",
        "n_kidnappings": "episodes", "n_episodes": "episodes", "n_rollouts": "rollouts",
        "epochs": "epochs"}


class _ParseError(Exception):
    """A bad command line, already phrased as the one line to print."""


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad command line in one line (no usage block)."""

    def error(self, message):
        raise _ParseError(f"{self.prog}: error: {message} (see `{self.prog} --help`)")


def _bounded(kind):
    """argparse type: an integer within LIMITS[kind]."""
    lo, hi = LIMITS[kind]

    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer in {lo}..{hi:,}, got {value}")
        return value
    return parse


def _finite(text):
    """argparse type: a finite float."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


def _noise_level(text):
    from egoloc.workspace.noise import MAX_LEVEL
    value = _finite(text)
    if not 0 <= value <= MAX_LEVEL:
        raise argparse.ArgumentTypeError(f"must be a level in 0..{MAX_LEVEL:g} (0 = clean, "
                                         f"1 = PSPNet-like), got {value:g}")
    return value


def _field(parser, flag, cls, name, **kw):
    """An option for field ``name`` of config dataclass ``cls``, with its default."""
    default = getattr(cls, name)
    if name in KIND and "choices" not in kw:
        kw.setdefault("type", _bounded(KIND[name]))
    parser.add_argument(flag, dest=name, default=default, **kw)



def _outputs(parser, what, default_out):
    """--runs (trained classifiers), --out and --force of an experiment writing ``what``."""
    parser.add_argument("--runs", default=TRAINED, help="trained classifiers")
    parser.add_argument("--out", help=f"folder for the {what} (default {default_out})")
    parser.add_argument("--force", action="store_true",
                        help=f"replace a {what} made with other settings")


def _jobs_options(parser):
    """--jobs and --scheduler: where the command's independent jobs run (egoloc.jobs)."""
    parser.add_argument("--jobs", type=_bounded("jobs"), default=None,
                        help="local worker processes (default: one per core; 1: in this "
                             "process)")
    parser.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                        help="run the jobs on this Dask scheduler (default: $EGOLOC_SCHEDULER)")


def _no_rebuild(parser):
    parser.add_argument("--no-rebuild", action="store_true",
                        help="stop with an error at a damaged or foreign classifier or planner "
                             "instead of announcing and rebuilding it")


def _runner(args):
    from egoloc.jobs import Runner
    return Runner(args.jobs, args.scheduler)


def _config(cls, args, *names):
    """``cls`` from the parsed values of its fields ``names``."""
    return cls(**{n: getattr(args, n) for n in names})


def cmd_workspace_show(args):
    from egoloc.experiments import demo
    check_output(args.output)
    return demo.show(args.name, args.output)


def cmd_render(args):
    from egoloc.experiments import demo
    check_output(args.output)
    return demo.render(args.name, args.pose, args.output, args.noise, args.rgb, args.seed)


def cmd_demo(args):
    from egoloc.experiments import demo
    check_output_dir(args.output)
    return demo.main(args.output, args.seed)


def cmd_dataset(args):
    from egoloc import dataset
    if (args.workspace is None) == (args.frames is None):
        raise ValueError("give a workspace name or --frames DIR (a recording), not both")
    args.workspace = args.workspace or args.frames
    check_output_dir(args.root, "dataset folder")
    config = _config(DatasetConfig, args, "workspace", "n_train", "n_test", "seed", "classes")
    with _runner(args) as runner:
        return dataset.main(config, root=args.root, runner=runner)


def cmd_export(args):
    from egoloc.workspace import frames
    return frames.main(args.workspace, args.out, args.lattice, args.bin, args.random,
                       args.noise, args.labels, args.seed)


def cmd_train(args):
    from egoloc.experiments import train
    return train.main(_config(TrainConfig, args, "workspace", "classifier", "classes", "n_train",
                              "n_test", "seed", "epochs"), root=args.runs, data_root=args.root,
                      force=args.force, rebuild=not args.no_rebuild)


def cmd_episode(args):
    from egoloc.experiments import table1
    if args.viz:
        check_output(args.viz)
    return table1.episode(args.workspace, args.mode, args.classifier, args.seed, args.runs,
                          args.table1, args.viz)


def cmd_reproduce(args):
    from egoloc.experiments import table1
    with _runner(args) as runner:
        return table1.main(args.quick, runner, args.workspaces.split(","), args.out, args.force,
                           rebuild=not args.no_rebuild)


def cmd_longterm(args):
    from egoloc.experiments import longterm
    args.unstick = not args.no_unstick
    return longterm.main(_config(LongtermConfig, args, "workspace", "classifier",
                                 "n_train_episodes", "n_eval_episodes", "unstick", "seed",
                                 "walk"),
                         runs_root=args.runs, out=args.out, force=args.force)


def cmd_study(args):
    from egoloc.experiments import policy_study
    config = _config(StudyConfig, args, "workspace", "n_val_episodes", "n_train_episodes")
    with _runner(args) as runner:
        return policy_study.run(config, out=args.out, runs_root=args.runs,
                                table1_dir=args.table1, force=args.force, runner=runner)


def cmd_headroom(args):
    from egoloc.experiments import headroom
    config = headroom.HeadroomConfig(tuple(args.workspaces.split(",")), args.classifier,
                                     args.n_episodes, n_rollouts=args.n_rollouts,
                                     n_skip=args.n_skip, knows=args.knows, margin=args.margin)
    with _runner(args) as runner:
        return headroom.run(config, out=args.out, runs_root=args.runs,
                            table1_dir=args.table1, force=args.force, runner=runner)


def cmd_peer(args):
    from egoloc.experiments import sb3_peer
    with _runner(args) as runner:
        return sb3_peer.run(sb3_peer.PeerConfig(args.table1, args.runs), args.out, runner)


def cmd_sweep(args):
    from egoloc.experiments import sweep
    with _runner(args) as runner:
        return sweep.main(args.config, args.out, runner, args.force)


def cmd_kidnap(args):
    from egoloc.experiments import kidnap
    return kidnap.main(_config(kidnap.KidnapConfig, args, "workspace", "classifier",
                               "n_kidnappings", "seed"), runs_root=args.runs, out=args.out,
                       force=args.force)


def cmd_speedup(args):
    from egoloc.experiments import speedup
    return speedup.main(args.quick, args.out,
                        args.workspaces.split(",") if args.workspaces else None)


def cmd_docs(args):
    from egoloc.experiments import publish
    return publish.main(args.runs, args.docs)


def cmd_bench(args):
    from egoloc.experiments import bench
    return bench.main(args.out, args.baseline or None, args.rounds)


def build_parser():
    p = _Parser(prog="egoloc", description=__doc__)
    p.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = p.add_subparsers(dest="command", required=True)
    views = (f"training views (default: {TRAIN_VIEWS_PER_CLASS} per place class of the preset)",
             "test views")

    ws = sub.add_parser("workspace", help="inspect workspaces")
    ws_sub = ws.add_subparsers(dest="what", required=True)
    show = ws_sub.add_parser("show", help="bird's-eye map with the 2 m grid")
    show.add_argument("name")
    show.add_argument("-o", "--output", default="map.png")
    show.set_defaults(func=cmd_workspace_show)

    r = sub.add_parser("render", help="render the semantic view of a pose")
    r.add_argument("name")
    r.add_argument("--pose", nargs=3, type=_finite, required=True, metavar=("X", "Y", "DEG"))
    r.add_argument("-o", "--output", default="view.png")
    r.add_argument("--noise", type=_noise_level, default=0.0,
                   help="segmentation noise level (1 = default)")
    r.add_argument("--rgb", action="store_true", help="shaded colour picture instead of labels")
    r.add_argument("--seed", type=_bounded("seed"), default=0)
    r.set_defaults(func=cmd_render)

    ds = sub.add_parser("dataset", help="perceived ego-maps of random poses -> data/WS/")
    ds.add_argument("workspace", metavar="name", nargs="?",
                    help="a preset, or a recording's folder")
    ds.add_argument("--frames", metavar="DIR", help="a recording (docs/frames.md)")
    _field(ds, "--train", DatasetConfig, "n_train", help=views[0])
    _field(ds, "--test", DatasetConfig, "n_test", help=views[1])
    _field(ds, "--seed", DatasetConfig, "seed")
    _field(ds, "--classes", DatasetConfig, "classes", choices=CLASSES)
    ds.add_argument("--root", default=DATA, help="dataset folder")
    _jobs_options(ds)
    ds.set_defaults(func=cmd_dataset)

    ex = sub.add_parser("export", help="write views of a workspace as a recording "
                                       "(egoloc-frames, docs/frames.md)")
    ex.add_argument("workspace", metavar="name")
    ex.add_argument("--out", required=True, metavar="DIR", help="new folder")
    how = ex.add_mutually_exclusive_group()
    how.add_argument("--lattice", type=_finite, metavar="M",
                     help="lattice step (m), with --bin: the default, 0.5 m x 30 deg")
    how.add_argument("--random", type=_bounded("views"), metavar="N", help="N random poses")
    ex.add_argument("--bin", type=_finite, default=30.0, metavar="DEG",
                    help="lattice heading bin (deg)")
    ex.add_argument("--noise", type=_noise_level, default=0.0,
                    help="segmentation noise level of the frames (0 = clean, 1 = default)")
    ex.add_argument("--labels", choices=("egoloc10", "ade20k150"), default="egoloc10")
    ex.add_argument("--seed", type=_bounded("seed"), default=0)
    ex.set_defaults(func=cmd_export)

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
    t.add_argument("--force", action="store_true",
                   help="replace a classifier trained with other settings")
    _no_rebuild(t)
    t.set_defaults(func=cmd_train)

    ep = sub.add_parser("episode", help="run and draw one test episode")
    ep.add_argument("workspace", metavar="name")
    ep.add_argument("--mode", choices=MODES, default=MODES[0])
    ep.add_argument("--classifier", choices=CLASSIFIERS, default=CLASSIFIERS[0])
    ep.add_argument("--seed", type=_bounded("index"), default=0,
                    help="test-episode index (as in Table 1), below its number of test episodes")
    ep.add_argument("--viz", metavar="PNG", help="draw the episode (paper's Fig. 6)")
    ep.add_argument("--runs", default=TRAINED, help="trained classifiers")
    ep.add_argument("--table1", default=TABLE1, help="trained planners")
    ep.set_defaults(func=cmd_episode)

    rp = sub.add_parser("reproduce", help="the paper's Table 1 -> runs/table1/")
    rp.add_argument("--quick", action="store_true", help="smoke version (a few minutes)")
    _jobs_options(rp)
    rp.add_argument("--workspaces", default=",".join(Table1Config.workspaces),
                    help="comma-separated presets")
    rp.add_argument("--out", help="folder for Table 1 (default runs/table1[-quick])")
    rp.add_argument("--force", action="store_true",
                    help="replace results made with other settings")
    _no_rebuild(rp)
    rp.set_defaults(func=cmd_reproduce)

    lt = sub.add_parser("longterm", help="planner training on one continuous walk")
    lt.add_argument("workspace", metavar="name", nargs="?", default=LongtermConfig.workspace)
    _field(lt, "--classifier", LongtermConfig, "classifier", choices=CLASSIFIERS)
    _field(lt, "--train-episodes", LongtermConfig, "n_train_episodes")
    _field(lt, "--eval-episodes", LongtermConfig, "n_eval_episodes")
    lt.add_argument("--no-unstick", action="store_true", help="no dead-end escape")
    _field(lt, "--seed", LongtermConfig, "seed")
    _field(lt, "--walk", LongtermConfig, "walk")
    _outputs(lt, "walk", "runs/longterm/WS[-no-unstick][-walkN]")
    lt.set_defaults(func=cmd_longterm)

    st = sub.add_parser("study", help="why the planner helps (validation episodes) "
                                      "-> runs/policy_study/WS/")
    st.add_argument("workspace", metavar="name", nargs="?", default=StudyConfig.workspace)
    _field(st, "--val-episodes", StudyConfig, "n_val_episodes")
    _field(st, "--train-episodes", StudyConfig, "n_train_episodes")
    st.add_argument("--table1", default=TABLE1, help="Table 1's planners")
    _outputs(st, "study", "runs/policy_study/WS")
    _jobs_options(st)
    st.set_defaults(func=cmd_study)

    hr = sub.add_parser("headroom", help="how much any planner could gain over the best fixed "
                                         "action: a pose oracle on validation episodes "
                                         "-> runs/headroom/")
    hr.add_argument("--workspaces", default=",".join(HeadroomConfig.workspaces),
                    help="comma-separated presets")
    _field(hr, "--classifier", HeadroomConfig, "classifier", choices=CLASSIFIERS)
    _field(hr, "--episodes", HeadroomConfig, "n_episodes")
    _field(hr, "--rollouts", HeadroomConfig, "n_rollouts")
    _field(hr, "--skip", HeadroomConfig, "n_skip", type=_bounded("index"),
           help="validation episodes skipped before the first scored one (at least those "
                "that chose the fixed action)")
    _field(hr, "--knows", HeadroomConfig, "knows", choices=HEADROOM_KNOWS,
           help="where rollouts start: the true pose (an oracle), the filter's particles, "
                "or those of its top-1 class")
    _field(hr, "--margin", HeadroomConfig, "margin", type=_bounded("margin"),
           help="winning rollouts by which an action must beat the fixed action")
    hr.add_argument("--table1", default=TABLE1, help="Table 1's best fixed actions")
    _outputs(hr, "headroom study", "runs/headroom/KNOWS-CLASSIFIER-rR-mM[-sSKIP]")
    _jobs_options(hr)
    hr.set_defaults(func=cmd_headroom)

    pe = sub.add_parser("peer", help="the deep-RL peer: stable-baselines3 PPO on Table 1's "
                                     "test episodes -> runs/sb3_peer/")
    pe.add_argument("--table1", default=TABLE1, help="the Table 1 run to score against")
    pe.add_argument("--runs", default=TRAINED, help="trained classifiers")
    pe.add_argument("--out", default="runs/sb3_peer", help="folder for the peer's tables")
    _jobs_options(pe)
    pe.set_defaults(func=cmd_peer)

    sw = sub.add_parser("sweep", help="a grid of Table 1 cells from a TOML / JSON config "
                                      "-> runs/sweep/NAME/ (resumes)")
    sw.add_argument("config", help="the sweep's .toml or .json file")
    sw.add_argument("--out", default="runs/sweep", help="folder of sweeps")
    sw.add_argument("--force", action="store_true", help="redo finished runs")
    _jobs_options(sw)
    sw.set_defaults(func=cmd_sweep)

    from egoloc.experiments.kidnap import KidnapConfig
    kd = sub.add_parser("kidnap", help="recovery from kidnappings, with and without each "
                                       "remedy -> runs/kidnap/WS/")
    kd.add_argument("workspace", metavar="name", nargs="?", default=KidnapConfig.workspace)
    _field(kd, "--classifier", KidnapConfig, "classifier", choices=CLASSIFIERS)
    _field(kd, "--kidnappings", KidnapConfig, "n_kidnappings")
    _field(kd, "--seed", KidnapConfig, "seed")
    _outputs(kd, "kidnapping experiment", "runs/kidnap/WS")
    kd.set_defaults(func=cmd_kidnap)

    su = sub.add_parser("speedup", help="wall time of reproduce from nothing with --jobs 1, "
                                        "every core and a Dask LocalCluster -> runs/speedup/")
    su.add_argument("--quick", action="store_true", help="time the smoke version")
    su.add_argument("--workspaces", help="comma-separated presets (default: all five)")
    su.add_argument("--out", default="runs/speedup", help="folder for the timings")
    su.set_defaults(func=cmd_speedup)

    b = sub.add_parser("bench", help="component benchmarks -> runs/bench/")
    b.add_argument("--out", default="runs/bench", help="folder for the benchmark")
    b.add_argument("--baseline", metavar="REF", default="",
                   help="also time the speed scripts under this git commit's tree, side by "
                        "side (e.g. c198c95) -> baseline.md")
    b.add_argument("--rounds", type=_bounded("rounds"), default=1,
                   help="runs of each speed script per tree (default 1)")
    b.set_defaults(func=cmd_bench)

    dc = sub.add_parser("docs", help="copy the README-ready results under runs/ into docs/")
    dc.add_argument("--runs", default="runs", help="results folder")
    dc.add_argument("--docs", default="docs", help="the committed docs folder")
    dc.set_defaults(func=cmd_docs)

    d = sub.add_parser("demo", help="maps and views of the five presets")
    d.add_argument("-o", "--output", default="runs/demo")
    d.add_argument("--seed", type=_bounded("seed"), default=0)
    d.set_defaults(func=cmd_demo)
    return p


def main(argv=None):
    try:
        args = build_parser().parse_args(argv)
    except _ParseError as e:
        print(e, file=sys.stderr)
        return 2
    try:
        print(args.func(args))
    except (KeyboardInterrupt, SystemError) as e:
        if not _interrupted(e):
            raise
        print(f"egoloc {args.command}: interrupted; no half-written file was kept",
              file=sys.stderr)
        return 130
    except (ValueError, OSError, JobError) as e:   # bad input, damaged or unwritable files;
        if args.debug:                               # a worker (or a timed child run) died
            raise
        print(f"egoloc {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return 1 if isinstance(e, JobError) else 2
    return 0


def _interrupted(e):
    """Whether `e` is a Ctrl-C. Inside a Numba kernel (e.g. while it boxes a returned array) the
    KeyboardInterrupt surfaces as a SystemError, possibly wrapped in another one: walk the chain."""
    seen = set()
    while e is not None and id(e) not in seen:      # an explicit cause can close a cycle
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _one_line(e):
    """An error as one line: OSErrors name their file, every message loses its newlines."""
    if isinstance(e, OSError) and e.filename and not isinstance(e, FileNotFoundError):
        text = f"cannot access {e.filename}: {e.strerror}"
    elif isinstance(e, FileNotFoundError) and e.filename:
        text = f"{e.filename}: no such file or folder"
    else:
        text = str(e)
    return " ".join(text.split())


if __name__ == "__main__":
    sys.exit(main())
