"""``egoloc planner-choice``: a planner over the Bayes filter's belief, chosen on one set of
validation episodes and tested against the best fixed action on another; its test row as it
falls.

Per preset, in the folder of a Bayes-filter Table 1 run (``egoloc reproduce --filter bayes``):
the candidates are the run's planners over the class posterior (the paper's NNQL, the
trained planner, the look-ahead planner) and the information-gain planner at horizons 1 and
2 (``InfoGainPlanner.from_lookahead``: the look-ahead's world model, the classifier's own
scores of its training views at the run's temperature as the observation model). Set A,
``n_choice`` validation episodes (streams ``choice_starts`` / ``choice_episode``): each
candidate's top-1; the best is chosen (ties: the earlier in CANDIDATES). Set B,
``n_confirm`` other validation episodes (``confirm_starts`` / ``confirm_episode``): the
chosen planner against the run's best fixed action on the same episodes, exact McNemar p.
Then the chosen planner on Table 1's test episodes, paired with the run's fixed row (its
episodes.csv), reported as it falls. Neither set has been used to train or choose anything
else. Writes runs/planner_choice/CLASSIFIER/ (choice.json, choice.md).
"""
from __future__ import annotations

import csv
import os
from dataclasses import asdict, dataclass

import numpy as np

from egoloc import locks
from egoloc.experiments.common import claim_output, mcnemar_p, start_poses, stream
from egoloc.fileio import write_json, write_text

CANDIDATES = ("active", "improved", "lookahead", "infogain-1", "infogain-2")
NAMES = {"active": "NNQL (the paper's planner)", "improved": "trained planner",
         "lookahead": "look-ahead", "infogain-1": "information gain, horizon 1",
         "infogain-2": "information gain, horizon 2", "fixed": "best fixed action"}
ALPHA = 0.05


@dataclass(frozen=True)
class ChoiceConfig:
    workspaces: tuple = ("ws800", "ws801", "ws802", "ws806", "ws808")
    classifier: str = "gcn"
    n_choice: int = 500
    n_confirm: int = 1_000

    def __post_init__(self):
        if self.n_choice < 1 or self.n_confirm < 1:
            raise ValueError("n_choice and n_confirm must be >= 1")


def _planner(robot, name, cfg, table1_dir, ws_name, clf_name, data_root, cache):
    """Give ``robot`` the candidate ``name`` (or "fixed") of the run in ``table1_dir``;
    ``cache`` (a dict) keeps the classifier's scores of its training views between calls."""
    from egoloc.experiments.table1_cells import set_planner, train_config
    if not name.startswith("infogain"):
        return set_planner(robot, name, cfg, table1_dir, ws_name, clf_name)
    from egoloc import dataset
    from egoloc.planners.infogain import InfoGainPlanner
    set_planner(robot, "lookahead", cfg, table1_dir, ws_name, clf_name)
    if "scores" not in cache:
        ds = dataset.get(train_config(cfg, ws_name, clf_name).dataset_config(),
                         root=data_root, progress=False)
        cache["scores"] = robot.classifier.scores_batch(ds.train.maps)
    robot.planner = InfoGainPlanner.from_lookahead(
        robot.planner, cache["scores"], robot.pf.temperature,
        horizon=int(name.rsplit("-", 1)[1]))


def _successes(robot, starts, seed, name):
    """(n,) 0/1 of the robot's active episodes from ``starts``, episode i drawing from a
    fresh generator of stream ``name`` (so every planner meets the same noise)."""
    return np.array([robot.episode(pose, "active", stream(seed, name, i), episode_index=i)
                     .success for i, pose in enumerate(starts)], np.int8)


def preset_job(choice, ws_name, table1_dir, runs_root, data_root):
    """One preset: every candidate on set A, the chosen one and the fixed action on set B,
    the chosen one on the test episodes; returns its record."""
    from egoloc.experiments.table1_cells import robot_of
    from egoloc.experiments.table1_config import Table1Config
    cfg = Table1Config.load(os.path.join(table1_dir, "config.json"))
    if cfg.filter != "bayes":
        raise ValueError(f"{table1_dir} is a Table 1 run of the {cfg.filter} filter; "
                         f"planner-choice reads a Bayes run (egoloc reproduce --filter bayes)")
    clf = choice.classifier
    robot = robot_of(cfg, ws_name, clf, runs_root, table1_dir)

    set_a = start_poses(robot.ws, choice.n_choice, cfg.seed, "choice_starts")
    set_b = start_poses(robot.ws, choice.n_confirm, cfg.seed, "confirm_starts")
    on_a, cache = {}, {}
    for name in CANDIDATES:
        _planner(robot, name, cfg, table1_dir, ws_name, clf, data_root, cache)
        on_a[name] = _successes(robot, set_a, cfg.seed, "choice_episode")
    chosen = max(CANDIDATES, key=lambda n: (on_a[n].mean(), -CANDIDATES.index(n)))
    on_b = {}
    for name in (chosen, "fixed"):
        _planner(robot, name, cfg, table1_dir, ws_name, clf, data_root, cache)
        on_b[name] = _successes(robot, set_b, cfg.seed, "confirm_episode")
    _planner(robot, chosen, cfg, table1_dir, ws_name, clf, data_root, cache)
    test = _successes(robot, start_poses(robot.ws, cfg.n_test_episodes, cfg.seed,
                                         "test_starts"), cfg.seed, "test_episode")
    rows = _table1_rows(table1_dir, ws_name, clf)
    fixed_test = rows["fixed"]
    return {"workspace": ws_name, "classifier": clf, "temperature": robot.pf.temperature,
            "set_a": {n: 100 * float(s.mean()) for n, s in on_a.items()}, "chosen": chosen,
            "set_b": {n: 100 * float(s.mean()) for n, s in on_b.items()},
            "set_b_p": mcnemar_p(on_b["fixed"], on_b[chosen]),
            "test": 100 * float(test.mean()), "test_fixed": 100 * float(fixed_test.mean()),
            "test_p": mcnemar_p(fixed_test, test),
            "test_equals_table1_row": (bool(np.array_equal(rows[chosen], test))
                                       if chosen in rows else None)}


def _table1_rows(table1_dir, ws_name, clf):
    """{mode: (n,) successes by episode index} of the run's episodes.csv for one cell."""
    rows = {}
    with open(os.path.join(table1_dir, "episodes.csv")) as f:
        for r in csv.DictReader(f):
            if r["workspace"] == ws_name and r["classifier"] == clf:
                rows.setdefault(r["mode"], {})[int(r["episode"])] = int(r["success"])
    return {m: np.array([v[i] for i in sorted(v)], np.int8) for m, v in rows.items()}


def markdown(records, choice, table1_dir):
    n_won = sum(r["set_b_p"] < ALPHA and r["set_b"][r["chosen"]] > r["set_b"]["fixed"]
                for r in records)
    lines = [f"# A planner over the Bayes filter's belief, chosen and then tested "
             f"({choice.classifier})", "",
             f"From the Bayes-filter Table 1 run in {table1_dir}. Set A: {choice.n_choice} "
             f"validation episodes per preset, every candidate, top-1 (%); the best is chosen. "
             f"Set B: {choice.n_confirm} other validation episodes, the chosen planner against "
             f"the best fixed action, exact McNemar p. Test: Table 1's test episodes, paired "
             f"with the run's fixed row.", "",
             "| preset | " + " | ".join(NAMES[c] for c in CANDIDATES) + " | chosen |",
             "|---|" + "---|" * (len(CANDIDATES) + 1)]
    for r in records:
        lines.append(f"| {r['workspace']} | " + " | ".join(
            f"**{r['set_a'][c]:.1f}**" if c == r["chosen"] else f"{r['set_a'][c]:.1f}"
            for c in CANDIDATES) + f" | {NAMES[r['chosen']]} |")
    lines += ["", "| preset | set B: chosen | set B: fixed | minus fixed | p | test: chosen | "
              "test: fixed | minus fixed | p |", "|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        b, f = r["set_b"][r["chosen"]], r["set_b"]["fixed"]
        lines.append(f"| {r['workspace']} | {b:.1f} | {f:.1f} | {b - f:+.1f} | "
                     f"{r['set_b_p']:.3g} | {r['test']:.1f} | {r['test_fixed']:.1f} | "
                     f"{r['test'] - r['test_fixed']:+.1f} | {r['test_p']:.3g} |")
    lines += ["", f"The chosen planner beats the best fixed action on set B (p < {ALPHA:g}) on "
              f"{n_won} of {len(records)} presets.", ""]
    return "\n".join(lines)


@locks.scope()
def run(choice=ChoiceConfig(), table1_dir="runs/table1-bayes", runs_root="runs/train",
        data_root="data", out=None, runner=None):
    """Every preset's job on ``runner``; writes choice.json and choice.md; returns the text."""
    from egoloc.jobs import Runner
    out = out or os.path.join("runs", "planner_choice", choice.classifier)
    claim_output(out, choice)
    runner = runner or Runner()
    records = runner.map(preset_job, [(choice, ws, table1_dir, runs_root, data_root)
                                      for ws in choice.workspaces],
                         desc="planner choice", name=lambda job: job[1])
    text = markdown(records, choice, table1_dir)
    write_json(os.path.join(out, "config.json"), asdict(choice))
    write_json(os.path.join(out, "choice.json"), records)
    write_text(os.path.join(out, "choice.md"), text)
    return text
