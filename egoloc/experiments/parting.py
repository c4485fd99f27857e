"""Where two runs of one walk part: a per-viewpoint trace, and the first difference of two.

``egoloc longterm ... --trace`` writes trace.csv into the walk's folder: for every viewpoint
a digest (the first 12 hex digits of SHA-1) of the classifier's scores (float64 bytes), of
their order (the classes sorted by score, ties by class index), and of the filter's class
scores after fusing them (the planner's state), then the top-1, the action taken (-1 at an
episode's last viewpoint) and the pose; and trace_scores.npy, the scores of the first
``SCORES_KEPT`` viewpoints. ``egoloc parting A B`` reads two such folders (the same
command on two machines, or under two settings) and names the first viewpoint at which
each stage differs, with the scores' difference there.
"""
from __future__ import annotations

import csv
import hashlib
import os

import numpy as np

from egoloc.fileio import atomic, write_csv, write_text

SCORES_KEPT = 4000        # viewpoints whose scores trace_scores.npy keeps (about 20 MB)
STAGES = (("scores", "the classifier's scores (bits)"),
          ("order", "the order of the classes by score"),
          ("state", "the filter's class scores (the planner's state)"),
          ("top1", "the filter's top-1"), ("action", "the action taken"),
          ("pose", "the pose"))


def digest(a):
    return hashlib.sha1(np.ascontiguousarray(a).tobytes()).hexdigest()[:12]


class Tracer:
    """``Robot.trace``: keeps each viewpoint's digests; ``add_cycles`` adds the episode's
    top-1s, actions and poses once it is over; ``save`` writes the folder's trace files."""

    def __init__(self):
        self.rows, self.scores = [], []

    def __call__(self, scores, state):
        if len(self.scores) < SCORES_KEPT:
            self.scores.append(np.array(scores, np.float64))
        order = np.lexsort((np.arange(len(scores)), -np.asarray(scores)))
        self.rows.append({"viewpoint": len(self.rows), "scores": digest(scores),
                          "order": digest(order.astype(np.int64)), "state": digest(state)})

    def add_cycles(self, episode, cycles):
        """The episode's cycles, one per viewpoint traced since the last call."""
        for row, c in zip(self.rows[len(self.rows) - len(cycles):], cycles):
            row.update(episode=episode, top1=c.top1, action=c.action,
                       pose=" ".join(f"{v:.9g}" for v in c.pose))

    def save(self, out):
        write_csv(os.path.join(out, "trace.csv"), self.rows)
        with atomic(os.path.join(out, "trace_scores.npy")) as tmp:
            with open(tmp, "wb") as f:
                np.save(f, np.array(self.scores))


def _read(folder):
    path = os.path.join(folder, "trace.csv")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no trace there; run the walk with --trace")
    with open(path) as f:
        return list(csv.DictReader(f))


def first_differences(a_dir, b_dir):
    """{stage: first viewpoint where the two traces differ, or None}, the number of
    viewpoints compared, and at the first viewpoint whose class order differs: the classes
    that changed places, their score gap in each run and the largest score difference over
    every viewpoint before it that both keep."""
    a, b = _read(a_dir), _read(b_dir)
    n = min(len(a), len(b))
    first = {}
    for stage, _ in STAGES:
        first[stage] = next((i for i in range(n) if a[i][stage] != b[i][stage]), None)
    result = {"viewpoints": n, "first": first}
    i = first["order"]
    sa, sb = (np.load(os.path.join(d, "trace_scores.npy")) for d in (a_dir, b_dir))
    kept = min(len(sa), len(sb))
    upto = kept if i is None else min(i + 1, kept)
    if upto:
        diff = np.abs(sa[:upto] - sb[:upto])
        scale = np.maximum(np.abs(sa[:upto]), 1e-30)
        result["scores_differ_at"] = int((diff > 0).any(axis=1).sum())
        result["scores_compared"] = int(upto)
        result["max_abs_difference"] = float(diff.max())
        result["max_relative_difference"] = float((diff / scale).max())
    if i is not None and i < kept:
        oa = np.lexsort((np.arange(sa.shape[1]), -sa[i]))
        ob = np.lexsort((np.arange(sb.shape[1]), -sb[i]))
        r = int(np.argmax(oa != ob))                 # the first rank whose class differs
        c1, c2 = int(oa[r]), int(ob[r])
        result["swap"] = {"rank": r, "classes": [c1, c2],
                          "gap_a": float(sa[i, c1] - sa[i, c2]),
                          "gap_b": float(sb[i, c1] - sb[i, c2]),
                          "score_a": float(sa[i, c1])}
    return result


def markdown(result, a_dir, b_dir):
    import json
    f = result["first"]
    lines = ["# Where two runs of one walk part", "",
             f"A: {a_dir}; B: {b_dir}; {result['viewpoints']} viewpoints compared.", ""]
    for name, folder in (("A", a_dir), ("B", b_dir)):
        path = os.path.join(folder, "metrics.json")
        if os.path.exists(path):
            with open(path) as fh:
                m = json.load(fh)
            lines.append(f"- {name}: evaluation top-1 {m['top1']:.1f} %, distance walked in "
                         f"training {m['distance_m']:.1f} m")
    lines += ["", "| stage | first viewpoint that differs |", "|---|---|"]
    lines += [f"| {text} | {'none' if f[s] is None else f[s]} |" for s, text in STAGES]
    if "max_abs_difference" in result:
        lines += ["", f"Scores of the first {result['scores_compared']} viewpoints up to "
                  f"that of the first reordering: {result['scores_differ_at']} differ in some "
                  f"bit, by at most {result['max_abs_difference']:.3g} "
                  f"({result['max_relative_difference']:.3g} relative)."]
    if "swap" in result:
        s = result["swap"]
        lines += ["", f"At viewpoint {f['order']}, rank {s['rank']}: A puts class "
                  f"{s['classes'][0]} there, B class {s['classes'][1]}; score of A's class "
                  f"minus B's: {s['gap_a']:.3g} in A, {s['gap_b']:.3g} in B (scores near "
                  f"{s['score_a']:.3g})."]
    return "\n".join(lines) + "\n"


def main(a_dir, b_dir, out=None):
    """``egoloc parting A B``: the table, written to ``out`` too when given."""
    result = first_differences(a_dir, b_dir)
    text = markdown(result, a_dir, b_dir)
    if out:
        write_text(out, text)
    return text.rstrip() + (f"\n-> {out}" if out else "")
