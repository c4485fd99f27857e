"""``egoloc docs`` (``make docs``): the README-ready files that the commands wrote under
``runs/`` copied into ``docs/runs/`` at the same relative path (``runs/`` is empty on a fresh
clone; ``docs/`` is committed). ``PUBLISHED`` is the manifest: a file under ``docs/runs/`` is
one that a command wrote, every other page under ``docs/`` is prose that quotes them
(``tests/test_readme.py`` holds the prose to that). Only files that exist are copied; each copy
is atomic.
"""
import glob
import os
import shutil

from egoloc.fileio import atomic

DOCS_RUNS = "runs"   # the manifest's files land in docs/runs/, mirroring runs/

# Globs under runs/, each with the command that writes it.
PUBLISHED = (
    "table1/table1.md",                       # egoloc reproduce
    "table1/timing.md",
    "table1/single_view.md",
    "table1/planner_check.md",
    "table1-bayes/table1.md",                 # egoloc reproduce --filter bayes
    "table1-lattice/table1.md",               # egoloc reproduce --workspaces REC,... --out runs/table1-lattice
    "sb3_peer/peer.md",                       # egoloc peer
    "sb3_peer-bayes/peer.md",                 # egoloc peer --table1 runs/table1-bayes --out runs/sb3_peer-bayes
    "bench/summary.md",                       # egoloc bench
    "bench/baseline.md",
    "bench/planners.md",
    "bench/timing.png",
    "bench/nodes.png",
    "policy_study/*/study.md",                # egoloc study WS
    "longterm/*/longterm.md",                 # egoloc longterm WS [--walk N]
    "longterm/*/path.png",
    "longterm/walks.md",                      # the long walks' table over several walks
    "longterm/parting-*.md",                  # egoloc parting A B --out runs/longterm/parting-NAME.md
    "soak/*/soak.md",                         # egoloc soak [WS]
    "soak/*/metrics.json",
    "soak/*/moments.csv",
    "soak/*/soak.png",
    "kidnap/*/kidnap.md",                     # egoloc kidnap WS
    "kidnap/*/recovery.png",
    "speedup/speedup.md",                     # egoloc speedup
    "headroom/*/headroom.md",                 # egoloc headroom
    "fusion/*/fusion.md",                     # egoloc fusion WS [--classifier C] [--policy P]
    "fusion/*/reliability.png",
    "fusion/summary.md",                      # egoloc fusion-summary runs/fusion/*
    "planner_choice/*/choice.md",             # egoloc planner-choice
    "histogram_study/*-study.md",             # the histogram study
    "histogram_study/*-curve.png",
    "histogram_fit/*-fit-budget.md",          # the histogram's fit budget
    "histogram_fit/*-fit-budget.json",
    "learning_curve/curve.md",                # the learning curves
    "learning_curve/curve.png",
    "sweep/coarseness/coarseness.md",         # egoloc sweep docs/sweeps/coarseness.toml
    "sweep/coarseness/coarseness.png",
    "episode/*.png",                          # egoloc episode ... --viz runs/episode/NAME.png
    "demo/gallery.png",                       # egoloc demo
    "demo/ws801_map.png",
    "walkthrough/walkthrough.md",             # make walkthrough
)


def published_files(runs="runs"):
    """The files under ``runs`` that the manifest names, sorted, as paths relative to it."""
    found = set()
    for pattern in PUBLISHED:
        found.update(os.path.relpath(p, runs) for p in glob.glob(os.path.join(runs, pattern)))
    return sorted(found)


def publish(runs="runs", docs="docs"):
    """Copy every published file found under ``runs`` to the same path under
    ``docs/runs``; returns the (source, target) pairs copied."""
    copied = []
    for rel in published_files(runs):
        src, dst = os.path.join(runs, rel), os.path.join(docs, DOCS_RUNS, rel)
        os.makedirs(os.path.dirname(dst), exist_ok=True)
        with atomic(dst) as tmp, open(src, "rb") as f_in, open(tmp, "wb") as f_out:
            shutil.copyfileobj(f_in, f_out)
        copied.append((src, dst))
    return copied


def main(runs="runs", docs="docs"):
    """``egoloc docs``: ``publish``, one line per file copied."""
    copied = publish(runs, docs)
    if not copied:
        return f"nothing to publish: no README-ready file under {runs}/ yet"
    return "\n".join(f"{src} -> {dst}" for src, dst in copied)
