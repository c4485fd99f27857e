"""The kidnapping experiment: its summary recounts its own trials, it replays alike, and a
kidnapping is measured from the first viewpoint after the teleport."""
import csv

import pytest

from egoloc.experiments import kidnap, train


def test_summary_counts_trials_as_written():
    cfg = kidnap.KidnapConfig(n_kidnappings=4, max_views=10)
    rows = [{"variant": v, "trial": i, "converged_after": c, "recovered_after": r}
            for v in kidnap.variants(cfg)
            for i, (c, r) in enumerate([(3, 1), (2, ""), ("", ""), (5, 7)])]
    s = kidnap.summary(rows, cfg)["paper"]
    assert (s["trials"], s["converged"], s["recovered"]) == (4, 3, 2)
    assert s["never_pct"] == pytest.approx(100 / 3)
    assert s["median_views"] == 4.0 and s["within_5_pct"] == pytest.approx(100 / 3)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("kidnap")
    train.run(train.TrainConfig("ws806", "histogram", n_train=600, n_test=50),
              root=str(root / "train"), data_root=str(root / "data"), progress=False)
    return root


def test_kidnappings_replay_alike_and_count_from_the_teleport(runs, monkeypatch):
    cfg = kidnap.KidnapConfig("ws806", "histogram", n_kidnappings=6, max_views=8,
                              n_particles=800)
    outs = []
    for k in range(2):
        results, out = kidnap.run(cfg, str(runs / f"out{k}"), str(runs / "train"),
                                  progress=False)
        with open(f"{out}/trials.csv") as f:
            outs.append(list(csv.DictReader(f)))
    assert outs[0] == outs[1]
    for name in kidnap.variants(cfg):         # trials 0, 1, ... until 6 kidnappings (or the cap)
        mine = [r for r in outs[0] if r["variant"] == name]
        assert [int(r["trial"]) for r in mine] == list(range(len(mine)))
        kidnapped = sum(r["converged_after"] != "" for r in mine)
        capped = len(mine) == kidnap.MAX_TRIALS * 6
        assert (kidnapped == 6 and mine[-1]["converged_after"] != "") or capped
    assert results == kidnap.summary(outs[0], cfg)
    # a recovery is counted at the first correct viewpoint after the teleport: replay one
    # trial by hand and record every top-1 of the recovery walk
    from egoloc.episode import LONGTERM_ACTIONS
    from egoloc.experiments.common import make_robot
    robot = make_robot("ws806", "histogram", LONGTERM_ACTIONS, 800, runs_root=str(runs / "train"),
                       unstick=True)
    seen = []
    sense = robot.sense

    def spy(pose, rng, times=None):
        out = sense(pose, rng, times)
        seen.append(out[3] == int(robot.places.classify(pose)[0]))
        return out
    monkeypatch.setattr(robot, "sense", spy)
    for i in range(6):
        seen.clear()
        r = kidnap.trial(robot, cfg, i)
        row = outs[0][i]                            # the "paper" variant's trial i
        assert (row["variant"], row["converged_after"], row["recovered_after"]) == (
            "paper", str(r["converged_after"] or ""), str(r["recovered_after"] or ""))
        if r["converged_after"] is None:
            assert len(seen) == cfg.max_views and not any(
                a and b for a, b in zip(seen, seen[1:]))
            continue
        after = seen[r["converged_after"]:]
        if r["recovered_after"] is None:
            assert len(after) == cfg.max_views and not any(after)
        else:
            assert after.index(True) + 1 == r["recovered_after"] == len(after)


def test_every_trial_replays_alone_with_injection(runs):
    """Trials are independent: trial i on a fresh filter gives what the experiment, which ran
    trials 0..i-1 on the same filter first, wrote for it."""
    from egoloc.episode import LONGTERM_ACTIONS
    from egoloc.experiments.common import make_robot
    from egoloc.rrpf import RRPF
    cfg = kidnap.KidnapConfig("ws806", "histogram", n_kidnappings=5, max_views=8,
                              n_particles=800, recovery_alpha=(0.05, 0.5))
    _, out = kidnap.run(cfg, str(runs / "inject"), str(runs / "train"), progress=False)
    with open(f"{out}/trials.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["variant"] == "inject"]
    for i in (4, 2):
        robot = make_robot("ws806", "histogram", LONGTERM_ACTIONS, 800,
                           runs_root=str(runs / "train"), unstick=True)
        robot.pf = RRPF(robot.ws, robot.places, 800, seed=0, recovery_alpha=(0.05, 0.5))
        r = kidnap.trial(robot, cfg, i)
        assert (rows[i]["converged_after"], rows[i]["recovered_after"]) == (
            str(r["converged_after"] or ""), str(r["recovered_after"] or ""))
