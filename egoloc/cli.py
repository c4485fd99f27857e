"""Command line: ``egoloc <command> ...`` (also ``python -m egoloc``).

``COMMANDS`` lists the commands in their groups, each with what it does and writes and what it
needs first: ``egoloc --help`` and each command's ``--help`` are made from it.

Every failure to read or write a file, every damaged input and every bad parameter is one line
on stderr and exit status 2 (``--debug`` shows the traceback); Ctrl-C is one line and 130.
Sizes, seeds and noise levels have upper bounds (``LIMITS``), checked when the arguments are
parsed, before any work.
"""
from __future__ import annotations

import argparse
import math
import os
import sys

from egoloc import locks
from egoloc.classifiers import NAMES as CLASSIFIERS
from egoloc.dataset import TRAIN_VIEWS_PER_CLASS, CLASSES, DatasetConfig
from egoloc.experiments.longterm import LongtermConfig
from egoloc.experiments.headroom import KNOWS as HEADROOM_KNOWS, HeadroomConfig
from egoloc.experiments.policy_study import StudyConfig
from egoloc.experiments.table1 import MODES, Table1Config
from egoloc.experiments.table1_config import FILTERS
from egoloc.jobs import JobError, limit_threads
from egoloc.experiments.train import TrainConfig
from egoloc.fileio import check_output, check_output_dir
from egoloc.jobs import MAX_JOBS
from egoloc.locks import NO_WAIT_ENV

DATA, TRAINED, TABLE1 = "data", "runs/train", "runs/table1"   # default folders
# (lowest, highest) value of each kind of integer option; a seed seeds a generator and is
# never a loop count, an episode index is checked against the run it replays
LIMITS = {"views": (1, 1_000_000), "episodes": (1, 1_000_000), "seed": (0, 2 ** 32 - 1),
          "epochs": (1, 1000), "jobs": (1, MAX_JOBS), "index": (0, 999_999), "rounds": (1, 20),
          "rollouts": (1, 1000), "margin": (0, 999), "iterations": (1, 100_000),
          "actions": (20, 100_000_000), "steps": (20, 10_000_000), "workers": (1, 64)}
KIND = {"n_train": "views", "n_test": "views", "n_train_episodes": "episodes",
        "n_eval_episodes": "episodes", "n_val_episodes": "episodes", "seed": "seed",
        "n_kidnappings": "episodes", "n_episodes": "episodes", "n_rollouts": "rollouts",
        "epochs": "epochs"}

ABOUT = """\
egoloc tells where a robot is in a building from what it sees, on a coarse map of places
(cells of 2 m x 30 deg): a graph network (or a semantic histogram) ranks the places from the
scene graph of each semantic view, a particle filter fuses the rankings over 4 viewpoints, and
a learnt planner chooses where to look next. It reproduces Iwata et al.'s active
self-localization on five simulated presets (ws800, ws801, ws802, ws806, ws808) or on a
recording of semantic frames (docs/frames.md).

usual order:
  make test; egoloc demo          check the install; the presets' maps and views
  egoloc reproduce --quick        Table 1's smoke version, about a minute
  egoloc reproduce                Table 1 (about 40 min on 2 cores): classifiers into
                                  runs/train/, planners and tables into runs/table1/
  egoloc episode ws806 --mode active --viz ep.png
                                  one test episode of Table 1, drawn
  egoloc study ws806 (and others) the studies below
  egoloc docs                     copy the results under runs/ into docs/

`egoloc COMMAND --help`: a command's options, and what it needs first in detail."""

# what the commands that replay Table 1's run need, in detail
TABLE1_RUN = "Table 1's classifiers in runs/train/ and planners in runs/table1/"
BUILDS_DATA = "it builds its dataset in data/ when missing"
# (group, ((command, what it does -> what it writes, what it needs first, that in detail,
# more about it), ...)): the grouped listing of `egoloc --help` (command, what, needs) and
# the description of each command's own --help (all of them)
COMMANDS = (
    ("run and look", (
        ("workspace show", "a workspace's bird's-eye map with the 2 m grid -> map.png",
         "nothing", "", ""),
        ("render", "the semantic view of one pose -> view.png", "nothing", "",
         "The label image the robot perceives at pose X Y DEG (--noise: with segmentation "
         "noise), or with --rgb a shaded colour picture."),
        ("episode", "replay one test episode of Table 1; --viz PNG draws it",
         "egoloc reproduce", "Table 1's classifier in runs/train/ and, for --mode active, "
                             "improved, lookahead and fixed, its planners in runs/table1/ "
                             "(with --quick: egoloc reproduce --quick's, in runs/*-quick/); "
                             "single and passive need only the classifier, which `egoloc "
                             "train WS` also makes",
         "Prints each viewpoint's pose, true place class, top-1 and action; --viz draws the "
         "episode as the paper's Fig. 6."),
        ("demo", "maps and views of the five presets -> runs/demo/", "nothing", "", ""),
    )),
    ("reproduce", (
        ("reproduce", "the paper's Table 1 -> data/, runs/train/, runs/table1/", "nothing",
         "it builds every dataset, classifier and planner, reusing those in data/ and "
         "runs/train/ made with the same settings",
         "Datasets into data/, classifiers into runs/train/, planners and Table 1 "
         "(table1.md, episodes.csv, ...) into runs/table1/; --quick: the smoke version in a "
         "few minutes, into runs/train-quick/ and runs/table1-quick/. --filter bayes: the "
         "same table with the Bayesian particle filter (its temperature fit on validation "
         "views, its planners trained over its posterior) into runs/table1-bayes[-quick]/, "
         "on the same classifiers, paired with the RRPF's rows when runs/table1[-quick]/ "
         "is there."),
    )),
    ("studies", (
        ("longterm", "planner training on one long walk -> runs/longterm/WS/",
         "nothing", "it uses the classifier in runs/train/, Table 1's after egoloc "
                    "reproduce, and trains one with egoloc train's defaults when there is "
                    "none",
         "The paper's long-term run: 10,000 training episodes on one continuous walk, then "
         "1,000 evaluation episodes with the planner frozen and 1,000 with it still "
         "learning."),
        ("parting", "where two runs of one walk part (printed, --out FILE)",
         "egoloc longterm --trace", "two walk folders written with `egoloc longterm ... "
                                    "--trace`",
         "The first viewpoint at which the classifier's scores, their order, the filter's "
         "state, the top-1, the action and the pose differ between the two traces, and by "
         "how much the scores differ: the same command on two machines, or under two "
         "settings."),
        ("walks", "one table of several long walks -> runs/longterm/walks.md",
         "egoloc longterm", "`egoloc longterm WS --walk N` into each folder given",
         "Per walk: training, frozen and still-learning evaluation top-1 with bootstrap "
         "intervals, their differences, the distance walked and the evaluation's start "
         "cells."),
        ("study", "Table 1's planner, a blind learner and retrained planners against every "
                  "fixed action: none beats the best -> runs/policy_study/WS/",
         "egoloc reproduce", TABLE1_RUN,
         "Every policy on the same validation episodes (never the test episodes): single "
         "view, random actions, each fixed action, Table 1's planner, planners retrained "
         "with other state words or posting caps, and a blind planner whose Q depends on "
         "the action only."),
        ("headroom", "the most any planner could gain -> runs/headroom/",
         "egoloc reproduce", "Table 1's classifiers in runs/train/, and its best fixed "
                             "actions in runs/table1/",
         "A ceiling on the gain of any planner over the best fixed action: an oracle that "
         "knows the true pose (--knows) picks each action by what-if rollouts, on "
         "validation episodes."),
        ("planner-choice", "a planner over the Bayes belief chosen on validation, tested on "
                           "other validation episodes -> runs/planner_choice/CLASSIFIER/",
         "egoloc reproduce --filter bayes",
         "the Bayes-filter Table 1 run in runs/table1-bayes/ (its planners, best fixed "
         "actions, temperatures and test rows), its classifiers and datasets",
         "Per preset: the NNQL, trained, look-ahead and information-gain (horizons 1 and 2) "
         "planners on one set of validation episodes, the best chosen; on a second set the "
         "chosen one against the best fixed action (exact McNemar p); then on Table 1's "
         "test episodes, as it falls."),
        ("kidnap", "recovery from kidnappings -> runs/kidnap/WS/",
         "egoloc train WS", "the classifier in runs/train/WS-CLASSIFIER/, which egoloc "
                            "reproduce also trains",
         "How often and how fast the filter recovers when the robot is teleported, for the "
         "paper's filter, resampling gated by the effective sample size, injection of "
         "uniform particles, and both."),
        ("sweep", "a grid of Table 1 cells (a TOML file) -> runs/sweep/NAME/",
         "nothing", "a sweep builds its own datasets and classifiers under "
                    "runs/sweep/NAME/, and resumes where it stopped", ""),
        ("coarseness", "what a finer place grid buys -> runs/sweep/coarseness/",
         "egoloc sweep", "the results of `egoloc sweep docs/sweeps/coarseness.toml` in "
                         "runs/sweep/coarseness/, or in DIR",
         "Reads the sweep's results.csv and timing.csv and writes coarseness.md and "
         "coarseness.png beside them: top-1, pose errors and costs per place grid."),
        ("peer", "a deep-RL peer (PPO) of the planner -> runs/sb3_peer/",
         "egoloc reproduce", TABLE1_RUN,
         "stable-baselines3's PPO trained for as many steps as the paper's planner and "
         "scored on Table 1's test episodes, paired with its rows."),
        ("learning-curve", "top-1 by training size and GCN width -> runs/learning_curve/",
         "nothing", "it builds its datasets in data/ when missing, 84,000 training views "
                    "per workspace",
         "Single-view top-1 on 4,000 validation views against 10,000 to 80,000 training "
         "views, for GCN widths 64 and 256 and the semantic histogram: curve.md, curve.json, "
         "curve.png."),
        ("histogram-study", "the histogram at its strongest -> runs/histogram_study/",
         "nothing", BUILDS_DATA,
         "The semantic histogram's k-NN (four similarities, three votes) and linear "
         "classifiers chosen on validation views, against the GCN on the same split, and "
         "why it falls behind: WS-study.md, WS-curve.png, WS-study.json."),
        ("histogram-fit", "the histogram's solver and fit budget -> runs/histogram_fit/",
         "nothing", BUILDS_DATA,
         "Validation top-1 and fit CPU time of the histogram's logistic regression at C = "
         "--c by solver (L-BFGS, SAGA, egoloc's SGD) and budget: WS-fit-budget.md and "
         ".json."),
        ("filter-ablation", "particle-filter variants on synthetic episodes (printed)",
         "nothing", "a simulated classifier; nothing is read or written",
         "Final top-1 of each variant of the filter (weighting, scores carried or reset, "
         "collisions, motion noise) on the same synthetic 4-view episodes."),
        ("fusion", "the filter against a particle-free fusion of the same views -> "
                   "runs/fusion/WS/", "egoloc train WS",
         "the classifier in runs/train/ (Table 1's after egoloc reproduce)",
         "A fixed turn in place on validation episodes: the RRPF's and the Bayesian particle "
         "filter's top-1 at the last viewpoint beside the same views fused along the "
         "commanded heading shift without particles, by the paper's reciprocal-rank rule and "
         "by Bayes (a temperature fit on the other fold's views), paired; the kinds of the "
         "RRPF's errors; both filters' calibration."),
        ("fusion-summary", "one table of several fusion runs -> runs/fusion/summary.md",
         "egoloc fusion", "`egoloc fusion` folders, each of a preset, classifier and policy",
         "Per folder: the RRPF's and the Bayesian filter's top-1 at the last viewpoint, "
         "their exact McNemar p and their NLL of the true class there."),
    )),
    ("benchmarks", (
        ("bench", "per-cycle and component timings -> runs/bench/", "nothing",
         "it trains ws801's GCN into runs/train/ when missing, and also times Table 1's "
         "planners when runs/table1/ holds them", ""),
        ("soak", "a million actions, the env under SubprocVecEnv, processes sharing cores "
                 "-> runs/soak/WS/", "nothing",
         "it uses the classifier in runs/train/ and trains one with egoloc train's "
         "defaults when there is none; about an hour on 2 cores",
         "One robot for 10^6 actions (random and planned, in and out of kidnappings) checked "
         "for particles and poses through walls and NaN, its memory and its cycle time "
         "against a fresh process timing the same cycles at the same moments; the Gymnasium "
         "env under stable-baselines3's SubprocVecEnv; egoloc processes started at once on "
         "every core. --part picks some; a rerun skips the parts done."),
        ("speedup", "wall time of reproduce on each job backend -> runs/speedup/", "nothing",
         "each backend runs egoloc reproduce in an empty folder of its own",
         "egoloc reproduce from nothing with --jobs 1, one worker per core and a Dask "
         "cluster, and whether their results are byte-identical."),
    )),
    ("data", (
        ("dataset", "scene graphs of random views -> data/WS/", "nothing", "",
         "Perceived ego-maps of random poses of a workspace or a recording, training and "
         "test views."),
        ("export", "a workspace's views as a recording of frames -> DIR", "nothing", "",
         "Semantic frames with their poses in the egoloc-frames format (docs/frames.md)."),
        ("train", "a single-view place classifier -> runs/train/WS-CLASSIFIER/",
         "nothing", "it reads the dataset that `egoloc dataset WS` writes to data/, and "
                    "builds it when missing",
         "Trains the GCN or the semantic histogram and scores it on the test views."),
    )),
    ("maintenance", (
        ("docs", "copy the results under runs/ into docs/", "the other commands",
         "the files they wrote under runs/; those not there yet are skipped", ""),
    )),
)

EXIT_CODES = """\
exit status: 0 done; 2 bad input (a bad argument, an unreadable, damaged or unwritable
file); 1 a worker died; 130 Ctrl-C. Each failure is one line on stderr (--debug: with its
traceback)."""


def _listing(name_width=17, what_width=60):
    """The grouped commands of `egoloc --help`, from COMMANDS: name, what it does and writes
    (wrapped in its column), what it needs first."""
    import textwrap
    lines = []
    for group, commands in COMMANDS:
        lines += ["", f"{group}:".ljust(2 + name_width + what_width + 2)
                  + "needs first:" if group == COMMANDS[0][0] else f"{group}:"]
        for name, what, needs, _, _ in commands:
            wrapped = textwrap.wrap(what, what_width, break_on_hyphens=False)
            lines.append(f"  {name:<{name_width}}{wrapped[0]:<{what_width}}  {needs}")
            lines += [" " * (2 + name_width) + more for more in wrapped[1:]]
    return "\n".join(lines)


def _add_command(sub, name, **kw):
    """The parser of command ``name`` (``workspace``: of ``workspace show``), its description
    from COMMANDS: what it does and writes, and what it needs first."""
    import textwrap
    what, needs, detail, more = next(entry[1:] for _, cmds in COMMANDS for entry in cmds
                                     if entry[0].split()[0] == name)
    paragraphs = (what[0].upper() + what[1:] + ".", more,
                  f"needs: {needs}" + (f" ({detail})" if detail else ""))
    text = "\n\n".join(textwrap.fill(t, 92, break_on_hyphens=False) for t in paragraphs if t)
    return sub.add_parser(name, description=text,
                          formatter_class=argparse.RawDescriptionHelpFormatter, **kw)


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


def _positive(text):
    """argparse type: a finite float above 0."""
    value = _finite(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a number above 0, got {value:g}")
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


def _no_wait(parser):
    """--no-wait: a folder that another live egoloc command is writing stops this one."""
    parser.add_argument("--no-wait", action="store_true",
                        help="stop with an error when another egoloc command is writing one "
                             "of its folders, instead of waiting for it to finish (also "
                             f"${NO_WAIT_ENV}=1)")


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
    suffix = "-quick" if args.quick else ""
    return table1.episode(args.workspace, args.mode, args.classifier, args.seed,
                          args.runs or TRAINED + suffix, args.table1 or TABLE1 + suffix,
                          args.viz)


def cmd_reproduce(args):
    from egoloc.experiments import table1
    with _runner(args) as runner:
        return table1.main(args.quick, runner, args.workspaces.split(","), args.out, args.force,
                           rebuild=not args.no_rebuild, filter=args.filter)


def cmd_longterm(args):
    from egoloc.experiments import longterm
    args.unstick = not args.no_unstick
    return longterm.main(_config(LongtermConfig, args, "workspace", "classifier",
                                 "n_train_episodes", "n_eval_episodes", "unstick", "seed",
                                 "walk"),
                         runs_root=args.runs, out=args.out, force=args.force, trace=args.trace)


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
    from egoloc.bench import speedup
    return speedup.main(args.quick, args.out,
                        args.workspaces.split(",") if args.workspaces else None)


def cmd_docs(args):
    from egoloc.experiments import publish
    return publish.main(args.runs, args.docs)


def cmd_bench(args):
    from egoloc.bench import bench
    return bench.main(args.out, args.baseline or None, args.rounds)


def cmd_planner_choice(args):
    from egoloc.experiments import planner_choice
    choice = planner_choice.ChoiceConfig(tuple(args.workspaces.split(",")), args.classifier,
                                         args.n_choice, args.n_confirm)
    with _runner(args) as runner:
        return planner_choice.run(choice, args.table1, args.runs, args.root, args.out, runner)


def cmd_parting(args):
    from egoloc.experiments import parting
    return parting.main(args.a, args.b, args.out)


def cmd_soak(args):
    from egoloc.experiments import soak
    cfg = _config(soak.SoakConfig, args, "workspace", "classifier", "filter", "n_actions",
                  "env_steps", "env_workers", "probe_episodes", "seed")
    return soak.main(cfg, tuple(args.part), runs_root=args.runs, out=args.out,
                     force=args.force)


def cmd_walks(args):
    from egoloc.experiments import longterm
    return longterm.walks(args.dirs, args.out).rstrip() + f"\n-> {args.out}"


def cmd_coarseness(args):
    from egoloc.experiments import coarseness
    return (coarseness.report(args.sweep).rstrip()
            + f"\n-> {args.sweep}/coarseness.md, coarseness.png")


def cmd_learning_curve(args):
    from egoloc.experiments import learning_curve
    from egoloc import workspace
    config = learning_curve.CurveConfig(workspaces=tuple(args.workspaces.split(",")))
    for ws in config.workspaces:                # an unknown one fails before any folder
        workspace.load(ws)
    check_output_dir(args.out)
    with _runner(args) as runner:
        rows = learning_curve.run(config, out=args.out, data_root=args.root, runner=runner)
    return learning_curve.curve_markdown(rows, config) + f"-> {args.out}/"


def cmd_histogram_study(args):
    from egoloc.experiments import histogram_study
    from egoloc import workspace
    from egoloc.workspace.frames import key
    workspace.load(args.workspace)              # an unknown one fails before any folder
    check_output_dir(args.out)
    with _runner(args) as runner:
        histogram_study.run(args.workspace, args.out,
                            histogram_study.StudyConfig(n_train=args.n_train),
                            data_root=args.root, runner=runner)
    stem = f"{args.out}/{key(args.workspace)}"
    return f"-> {stem}-study.md, {stem}-curve.png, {stem}-study.json"


def cmd_histogram_fit(args):
    from egoloc.experiments import histogram_study
    from egoloc import workspace
    from egoloc.workspace.frames import key
    workspace.load(args.workspace)              # an unknown one fails before any folder
    check_output_dir(args.out)
    with _runner(args) as runner:
        histogram_study.fit_budget(args.workspace, args.out, args.c,
                                   histogram_study.StudyConfig(n_train=args.n_train),
                                   lbfgs_iters=tuple(args.lbfgs_iters),
                                   saga_epochs=tuple(args.saga_epochs), data_root=args.root,
                                   runner=runner)
    stem = f"{args.out}/{key(args.workspace)}"
    return f"-> {stem}-fit-budget.md, {stem}-fit-budget.json"


def cmd_fusion(args):
    from egoloc import workspace
    from egoloc.experiments import fusion
    workspace.load(args.workspace)              # an unknown one fails before any folder
    config = fusion.FusionConfig(args.workspace, args.classifier, args.action, args.n_episodes,
                                 args.policy, args.variants)
    return fusion.run(config, out=args.out, runs_root=args.runs)


def cmd_fusion_summary(args):
    from egoloc.experiments import fusion
    return fusion.summary(args.dirs, args.out).rstrip() + f"\n-> {args.out}"


def cmd_filter_ablation(args):
    from egoloc.bench.lab_rrpf import ablation
    top1 = ablation(args.workspace, n_episodes=args.n_episodes, seed=args.seed)
    width = max(map(len, top1))
    return "\n".join([f"final top-1 of {args.n_episodes} synthetic {args.workspace} episodes "
                      f"(seed {args.seed}):"]
                     + [f"  {name:<{width}}  {acc:.3f}" for name, acc in top1.items()])


def build_parser():
    p = _Parser(prog="egoloc", description=ABOUT + "\n" + _listing(), epilog=EXIT_CODES,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    # no help= to add_parser: the commands are listed, grouped, in the description
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND",
                           help="one of the commands above")
    views = (f"training views (default: {TRAIN_VIEWS_PER_CLASS} per place class of the preset)",
             "test views")

    ws = _add_command(sub, "workspace")
    ws_sub = ws.add_subparsers(dest="what", required=True)
    show = ws_sub.add_parser("show", help="bird's-eye map with the 2 m grid",
                             description=ws.description,
                             formatter_class=argparse.RawDescriptionHelpFormatter)
    show.add_argument("name")
    show.add_argument("-o", "--output", default="map.png")
    show.set_defaults(func=cmd_workspace_show)

    r = _add_command(sub, "render")
    r.add_argument("name")
    r.add_argument("--pose", nargs=3, type=_finite, required=True, metavar=("X", "Y", "DEG"))
    r.add_argument("-o", "--output", default="view.png")
    r.add_argument("--noise", type=_noise_level, default=0.0,
                   help="segmentation noise level (1 = default)")
    r.add_argument("--rgb", action="store_true", help="shaded colour picture instead of labels")
    r.add_argument("--seed", type=_bounded("seed"), default=0)
    r.set_defaults(func=cmd_render)

    ds = _add_command(sub, "dataset")
    ds.add_argument("workspace", metavar="name", nargs="?",
                    help="a preset, or a recording's folder")
    ds.add_argument("--frames", metavar="DIR", help="a recording (docs/frames.md)")
    _field(ds, "--train", DatasetConfig, "n_train", help=views[0])
    _field(ds, "--test", DatasetConfig, "n_test", help=views[1])
    _field(ds, "--seed", DatasetConfig, "seed")
    _field(ds, "--classes", DatasetConfig, "classes", choices=CLASSES)
    ds.add_argument("--root", default=DATA, help="dataset folder")
    _jobs_options(ds)
    _no_wait(ds)
    ds.set_defaults(func=cmd_dataset)

    ex = _add_command(sub, "export")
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

    t = _add_command(sub, "train")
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
    _no_wait(t)
    t.set_defaults(func=cmd_train)

    ep = _add_command(sub, "episode")
    ep.add_argument("workspace", metavar="name")
    ep.add_argument("--mode", choices=MODES, default=MODES[0])
    ep.add_argument("--classifier", choices=CLASSIFIERS, default=CLASSIFIERS[0])
    ep.add_argument("--seed", type=_bounded("index"), default=0,
                    help="test-episode index (as in Table 1), below its number of test episodes")
    ep.add_argument("--viz", metavar="PNG", help="draw the episode (paper's Fig. 6)")
    ep.add_argument("--quick", action="store_true",
                    help="an episode of the quick run (egoloc reproduce --quick): its "
                         f"classifiers in {TRAINED}-quick/, its planners in {TABLE1}-quick/")
    ep.add_argument("--runs", help=f"trained classifiers (default {TRAINED}[-quick])")
    ep.add_argument("--table1", help=f"trained planners (default {TABLE1}[-quick])")
    ep.set_defaults(func=cmd_episode)

    rp = _add_command(sub, "reproduce")
    rp.add_argument("--quick", action="store_true", help="smoke version (about a minute on 2 cores)")
    _jobs_options(rp)
    rp.add_argument("--workspaces", default=",".join(Table1Config.workspaces),
                    help="comma-separated presets")
    rp.add_argument("--filter", choices=FILTERS, default=Table1Config.filter,
                    help="the robot's particle filter: the paper's RRPF, or the Bayesian "
                         "particle filter (default: %(default)s)")
    rp.add_argument("--out", help="folder for Table 1 (default runs/table1[-bayes][-quick])")
    rp.add_argument("--force", action="store_true",
                    help="replace results made with other settings")
    _no_rebuild(rp)
    _no_wait(rp)
    rp.set_defaults(func=cmd_reproduce)

    lt = _add_command(sub, "longterm")
    lt.add_argument("workspace", metavar="name", nargs="?", default=LongtermConfig.workspace)
    _field(lt, "--classifier", LongtermConfig, "classifier", choices=CLASSIFIERS)
    _field(lt, "--train-episodes", LongtermConfig, "n_train_episodes")
    _field(lt, "--eval-episodes", LongtermConfig, "n_eval_episodes")
    lt.add_argument("--no-unstick", action="store_true", help="no dead-end escape")
    _field(lt, "--seed", LongtermConfig, "seed")
    _field(lt, "--walk", LongtermConfig, "walk")
    lt.add_argument("--trace", action="store_true",
                    help="also write trace.csv and trace_scores.npy, for egoloc parting")
    _outputs(lt, "walk", "runs/longterm/WS[-no-unstick][-walkN]")
    _no_wait(lt)
    lt.set_defaults(func=cmd_longterm)

    st = _add_command(sub, "study")
    st.add_argument("workspace", metavar="name", nargs="?", default=StudyConfig.workspace)
    _field(st, "--val-episodes", StudyConfig, "n_val_episodes")
    _field(st, "--train-episodes", StudyConfig, "n_train_episodes")
    st.add_argument("--table1", default=TABLE1, help="Table 1's planners")
    _outputs(st, "study", "runs/policy_study/WS")
    _jobs_options(st)
    _no_wait(st)
    st.set_defaults(func=cmd_study)

    hr = _add_command(sub, "headroom")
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
    _no_wait(hr)
    hr.set_defaults(func=cmd_headroom)

    pe = _add_command(sub, "peer")
    pe.add_argument("--table1", default=TABLE1, help="the Table 1 run to score against")
    pe.add_argument("--runs", default=TRAINED, help="trained classifiers")
    pe.add_argument("--out", default="runs/sb3_peer", help="folder for the peer's tables")
    _jobs_options(pe)
    pe.set_defaults(func=cmd_peer)

    sw = _add_command(sub, "sweep")
    sw.add_argument("config", help="the sweep's .toml or .json file")
    sw.add_argument("--out", default="runs/sweep", help="folder of sweeps")
    sw.add_argument("--force", action="store_true", help="redo finished runs")
    _jobs_options(sw)
    _no_wait(sw)
    sw.set_defaults(func=cmd_sweep)

    from egoloc.experiments.kidnap import KidnapConfig
    kd = _add_command(sub, "kidnap")
    kd.add_argument("workspace", metavar="name", nargs="?", default=KidnapConfig.workspace)
    _field(kd, "--classifier", KidnapConfig, "classifier", choices=CLASSIFIERS)
    _field(kd, "--kidnappings", KidnapConfig, "n_kidnappings")
    _field(kd, "--seed", KidnapConfig, "seed")
    _outputs(kd, "kidnapping experiment", "runs/kidnap/WS")
    _no_wait(kd)
    kd.set_defaults(func=cmd_kidnap)

    su = _add_command(sub, "speedup")
    su.add_argument("--quick", action="store_true", help="time the smoke version")
    su.add_argument("--workspaces", help="comma-separated presets (default: all five)")
    su.add_argument("--out", default="runs/speedup", help="folder for the timings")
    su.set_defaults(func=cmd_speedup)

    b = _add_command(sub, "bench")
    b.add_argument("--out", default="runs/bench", help="folder for the benchmark")
    b.add_argument("--baseline", metavar="REF", default="",
                   help="also time the speed scripts under this git commit's tree, side by "
                        "side (make bench's default: BASELINE in the Makefile) -> baseline.md")
    b.add_argument("--rounds", type=_bounded("rounds"), default=1,
                   help="runs of each speed script per tree (default 1)")
    b.set_defaults(func=cmd_bench)

    dc = _add_command(sub, "docs")
    dc.add_argument("--runs", default="runs", help="results folder")
    dc.add_argument("--docs", default="docs", help="the committed docs folder")
    dc.set_defaults(func=cmd_docs)

    d = _add_command(sub, "demo")
    d.add_argument("-o", "--output", default="runs/demo")
    d.add_argument("--seed", type=_bounded("seed"), default=0)
    d.set_defaults(func=cmd_demo)

    from egoloc.experiments.planner_choice import ChoiceConfig
    pc = _add_command(sub, "planner-choice")
    pc.add_argument("--workspaces", default=",".join(ChoiceConfig.workspaces),
                    help="comma-separated presets")
    _field(pc, "--classifier", ChoiceConfig, "classifier", choices=CLASSIFIERS)
    _field(pc, "--choice-episodes", ChoiceConfig, "n_choice", type=_bounded("episodes"))
    _field(pc, "--confirm-episodes", ChoiceConfig, "n_confirm", type=_bounded("episodes"))
    pc.add_argument("--table1", default="runs/table1-bayes",
                    help="the Bayes-filter Table 1 run (default runs/table1-bayes)")
    pc.add_argument("--runs", default=TRAINED, help="trained classifiers")
    pc.add_argument("--root", default=DATA, help="dataset folder")
    pc.add_argument("--out", help="folder (default runs/planner_choice/CLASSIFIER)")
    _jobs_options(pc)
    _no_wait(pc)
    pc.set_defaults(func=cmd_planner_choice)

    pt = _add_command(sub, "parting")
    pt.add_argument("a", metavar="A", help="a walk's folder written with --trace")
    pt.add_argument("b", metavar="B", help="another one, of the same command")
    pt.add_argument("--out", help="also write the table to this file")
    pt.set_defaults(func=cmd_parting)

    from egoloc.experiments.soak import PARTS, SoakConfig
    sk = _add_command(sub, "soak")
    sk.add_argument("workspace", metavar="name", nargs="?", default=SoakConfig.workspace)
    _field(sk, "--classifier", SoakConfig, "classifier", choices=CLASSIFIERS)
    _field(sk, "--filter", SoakConfig, "filter", choices=("rrpf", "bayes"))
    _field(sk, "--actions", SoakConfig, "n_actions", type=_bounded("actions"))
    _field(sk, "--env-steps", SoakConfig, "env_steps", type=_bounded("steps"))
    _field(sk, "--env-workers", SoakConfig, "env_workers", type=_bounded("workers"))
    _field(sk, "--probe-episodes", SoakConfig, "probe_episodes", type=_bounded("episodes"))
    _field(sk, "--seed", SoakConfig, "seed")
    sk.add_argument("--part", nargs="+", choices=PARTS + ("probe",), default=list(PARTS),
                    help="which parts (default all; probe: time the probe in this process "
                         "and print it, as the cores part runs it)")
    _outputs(sk, "soak", "runs/soak/WS")
    _no_wait(sk)
    sk.set_defaults(func=cmd_soak)

    wk = _add_command(sub, "walks")
    wk.add_argument("dirs", metavar="DIR", nargs="+",
                    help="a finished walk's folder (egoloc longterm ... --out DIR)")
    wk.add_argument("--out", default="runs/longterm/walks.md",
                    help="the table's file (default runs/longterm/walks.md)")
    wk.set_defaults(func=cmd_walks)

    co = _add_command(sub, "coarseness")
    co.add_argument("sweep", metavar="DIR", nargs="?", default="runs/sweep/coarseness",
                    help="the sweep's folder (default runs/sweep/coarseness)")
    co.set_defaults(func=cmd_coarseness)

    from egoloc.experiments.learning_curve import CurveConfig
    from egoloc.experiments.histogram_study import StudyConfig as HistogramStudyConfig
    lc = _add_command(sub, "learning-curve")
    lc.add_argument("--workspaces", default=",".join(CurveConfig.workspaces),
                    help="comma-separated presets")
    lc.add_argument("--root", default=DATA, help="dataset folder")
    lc.add_argument("--out", default="runs/learning_curve", help="folder for the curves")
    _jobs_options(lc)
    _no_wait(lc)
    lc.set_defaults(func=cmd_learning_curve)

    for name, func, out in (("histogram-study", cmd_histogram_study, "runs/histogram_study"),
                            ("histogram-fit", cmd_histogram_fit, "runs/histogram_fit")):
        hs = _add_command(sub, name)
        hs.add_argument("workspace", metavar="name")
        _field(hs, "--train", HistogramStudyConfig, "n_train",
               help="training views of the dataset; its last fifth are the validation views")
        if name == "histogram-fit":
            hs.add_argument("--c", type=_positive, required=True,
                            help="the logistic regression's C (inverse regularization)")
            hs.add_argument("--lbfgs-iters", nargs="*", type=_bounded("iterations"),
                            default=[30, 100], metavar="N",
                            help="scikit-learn L-BFGS iteration budgets (default 30 100; "
                                 "none: no L-BFGS row)")
            hs.add_argument("--saga-epochs", nargs="*", type=_bounded("iterations"),
                            default=[10, 20], metavar="N",
                            help="scikit-learn SAGA epoch budgets (default 10 20)")
        hs.add_argument("--root", default=DATA, help="dataset folder")
        hs.add_argument("--out", default=out, help=f"output folder (default {out})")
        _jobs_options(hs)
        _no_wait(hs)
        hs.set_defaults(func=func)

    fa = _add_command(sub, "filter-ablation")
    fa.add_argument("workspace", metavar="name", nargs="?", default="ws801")
    fa.add_argument("--episodes", dest="n_episodes", type=_bounded("episodes"), default=200,
                    help="synthetic 4-view episodes (default 200)")
    fa.add_argument("--seed", type=_bounded("seed"), default=0)
    fa.set_defaults(func=cmd_filter_ablation)

    from egoloc.episode import TABLE1_ACTIONS
    from egoloc.experiments.fusion import FusionConfig
    fu = _add_command(sub, "fusion")
    fu.add_argument("workspace", metavar="name", nargs="?", default=FusionConfig.workspace)
    _field(fu, "--classifier", FusionConfig, "classifier", choices=CLASSIFIERS)
    fu.add_argument("--action", type=int, choices=range(len(TABLE1_ACTIONS)),
                    default=FusionConfig.action,
                    help="index into Table 1's actions, a turn in place (default 3: +90 deg)")
    _field(fu, "--episodes", FusionConfig, "n_episodes")
    _field(fu, "--policy", FusionConfig, "policy", choices=("fixed", "random"),
           help="the fixed turn of --action, or random actions of Table 1's set (then no "
                "particle-free fusion: the two filters only)")
    fu.add_argument("--variants", action="store_true",
                    help="also the RRPF's resampling variants on the same views, one chosen "
                         "on the even episodes and scored on the odd ones")
    fu.add_argument("--runs", default=TRAINED, help="trained classifiers")
    fu.add_argument("--out", help="folder (default runs/fusion/WS[-CLASSIFIER][-random])")
    fu.set_defaults(func=cmd_fusion)

    fs = _add_command(sub, "fusion-summary")
    fs.add_argument("dirs", metavar="DIR", nargs="+", help="a finished egoloc fusion folder")
    fs.add_argument("--out", default="runs/fusion/summary.md",
                    help="the table's file (default runs/fusion/summary.md)")
    fs.set_defaults(func=cmd_fusion_summary)
    return p


def main(argv=None):
    try:
        args = build_parser().parse_args(argv)
    except _ParseError as e:
        print(e, file=sys.stderr)
        return 2
    try:
        limit_threads()
        with locks.waiting(not getattr(args, "no_wait", False) and locks.env_waits()):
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


def run(argv=None):
    """The ``egoloc`` program: ``main``, then exit with its status. After a Ctrl-C (130) or a
    dead worker (1), once the line is printed and every pool is stopped, the process ends
    without waiting for other threads: a worker killed in the middle of sending its result
    leaves the pool's manager thread (concurrent.futures, not a daemon) blocked on the
    half-sent message for ever, and the interpreter's shutdown would wait for it."""
    code = main(argv)
    if code in (1, 130):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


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
    """An error as one line: OSErrors name their file, a full disk (ENOSPC, EDQUOT, EIO)
    also the space needed and the space free in the file's folder; every message loses its
    newlines."""
    from egoloc.fileio import FULL_DISK, DiskFull, disk_full_message
    if isinstance(e, DiskFull):
        text = str(e)
    elif isinstance(e, OSError) and e.errno in FULL_DISK and e.filename:
        text = disk_full_message(os.fspath(e.filename), e.strerror, code=e.errno)
    elif isinstance(e, OSError) and e.filename and not isinstance(e, FileNotFoundError):
        text = f"cannot access {e.filename}: {e.strerror}"
    elif isinstance(e, FileNotFoundError) and e.filename:
        text = f"{e.filename}: no such file or folder"
    else:
        text = str(e)
    return " ".join(text.split())


if __name__ == "__main__":
    run()
