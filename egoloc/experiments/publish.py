"""``egoloc docs`` (``make docs``): the README-ready files that the experiments wrote under
``runs/`` copied into ``docs/``, where the README quotes them (``runs/`` is empty on a fresh
clone; ``docs/`` is committed). Only files that exist are copied; each copy is atomic.
"""
import glob
import os
import shutil

from egoloc.fileio import atomic

# runs/ file (a glob; * is kept in the docs name) -> docs/ file
PUBLISHED = {
    "table1/table1.md": "table1.md",
    "table1/timing.md": "reproduce_timing.md",
    "table1/single_view.md": "single_view.md",
    "table1/planner_check.md": "planner_check.md",
    "sb3_peer/peer.md": "sb3_peer.md",
    "bench/summary.md": "bench_summary.md",
    "bench/baseline.md": "bench_baseline.md",
    "bench/planners.md": "bench_planners.md",
    "bench/timing.png": "timing.png",
    "bench/nodes.png": "nodes.png",
    "policy_study/*/study.md": "policy_study_*.md",
    "longterm/*/longterm.md": "longterm_*.md",
    "longterm/walks.md": "longterm_walks.md",
    "longterm/*/path.png": "longterm_path_*.png",
    "kidnap/*/kidnap.md": "kidnap_*.md",
    "kidnap/*/recovery.png": "kidnap_recovery_*.png",
    "speedup/speedup.md": "speedup.md",
    "headroom/*/headroom.md": "headroom_*.md",
    "histogram_study/*/study.md": "histogram_study_*.md",
    "histogram_study/*/curve.png": "histogram_study_*.png",
}


def publish(runs="runs", docs="docs"):
    """Copy every published file found under ``runs`` into ``docs``; returns the (source,
    target) pairs copied."""
    copied = []
    for pattern, target in PUBLISHED.items():
        head, _, tail = pattern.partition("*")
        for src in sorted(glob.glob(os.path.join(runs, pattern))):
            rel = os.path.relpath(src, runs)
            star = rel[len(head):len(rel) - len(tail)] if "*" in pattern else ""
            dst = os.path.join(docs, target.replace("*", star))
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
