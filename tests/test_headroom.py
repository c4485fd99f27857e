import numpy as np
import pytest

from egoloc.cli import main
from egoloc.episode import TABLE1_ACTIONS, Robot
from egoloc.experiments import headroom
from egoloc.experiments.headroom import HeadroomConfig
from egoloc.planners import FixedAction
from egoloc.rrpf import RRPF, reciprocal_ranks
from egoloc.workspace import SegmentationNoise


@pytest.fixture(scope="module")
def parts(presets, perceived_histogram):
    ws = presets["ws806"]
    return (ws, *perceived_histogram(ws, 600))


def _robot(parts, base):
    ws, places, clf = parts
    return Robot(ws, places, clf, RRPF(ws, places, 2000, seed=0), FixedAction(base),
                 SegmentationNoise(), TABLE1_ACTIONS)


def test_restore_gives_back_the_belief_a_plain_filter_reaches(parts):
    """A filter restored after a what-if rollout goes on exactly as one that never rolled out."""
    ws, places, _ = parts
    rng = np.random.default_rng(4)
    rr = [reciprocal_ranks(rng.random(places.n_classes)) for _ in range(3)]
    plain, probed = RRPF(ws, places, 2000, seed=0), RRPF(ws, places, 2000, seed=0)
    for pf in (plain, probed):
        pf.reset(np.random.default_rng(9))
        pf.update(rr[0])
    snap = probed.snapshot()
    probed.predict(TABLE1_ACTIONS[0])          # the what-if: another action, other draws
    probed.update(rr[2])
    probed.restore(snap, np.random.default_rng(1))
    probed.predict(TABLE1_ACTIONS[6])
    probed.update(rr[1])
    probed.restore(snap)
    for pf in (plain, probed):
        pf.predict(TABLE1_ACTIONS[3])
        pf.update(rr[1])
    np.testing.assert_array_equal(probed.class_scores(), plain.class_scores())
    np.testing.assert_array_equal(probed.poses(), plain.poses())
    assert probed.top1() == plain.top1()


def test_an_oracle_that_keeps_the_fixed_action_replays_the_fixed_episode(parts, monkeypatch):
    """The pairing the report relies on: the rollouts leave the episode's own draws alone."""
    base = 3
    oracle, fixed = _robot(parts, base), _robot(parts, base)
    calls, real = [], headroom.rollout_values

    def rollouts_then_base(robot, pose, b, t, n, seed, episode, knows):
        calls.append(t)
        wins = real(robot, pose, b, t, n, seed, episode, knows)
        return np.where(np.arange(len(wins)) == b, wins.max(), wins)   # b always among the best
    monkeypatch.setattr(headroom, "rollout_values", rollouts_then_base)
    starts = parts[0].sample_free_poses(4, np.random.default_rng(2))
    for i, pose in enumerate(starts):
        ok, actions = headroom.oracle_episode(oracle, pose, np.random.default_rng([7, i]), base,
                                              2, 0, i)
        expect = fixed.episode(pose, "active", np.random.default_rng([7, i]), i)
        assert actions == [base] * (oracle.n_cycles - 1)
        assert ok == expect.success
        np.testing.assert_array_equal(oracle.pf.class_scores(), fixed.pf.class_scores())
    assert calls == [0, 1, 2] * 4


def test_rollout_values_count_what_a_plain_loop_counts(parts):
    """Each action's wins are the rollouts whose last top-1 is the true class, recounted here
    with the robot's own episode loop from the same belief and generators."""
    import copy
    base, t = 4, 1
    robot = _robot(parts, base)
    pose = parts[0].sample_free_poses(1, np.random.default_rng(3))[0]
    robot.pf.reset(np.random.default_rng(5))
    robot.sense(pose, np.random.default_rng(6))
    reference = copy.deepcopy(robot.pf)
    wins = headroom.rollout_values(robot, pose, base, t, 3, 0, 11)
    expect = np.zeros(len(TABLE1_ACTIONS), int)
    for a in range(len(TABLE1_ACTIONS)):
        for r in range(3):
            sim = headroom.stream(0, "headroom_rollout", 11, t, r)
            pf = copy.deepcopy(reference)
            for kind, pool in pf._pools.items():        # as restore(snap, sim) draws them
                pf._offsets[kind] = int(sim.integers(0, pool.shape[0]))
            pf._restart_rng = sim
            p, action = pose, a
            for _ in range(t + 1, robot.n_cycles):
                p, info = parts[0].step(p, TABLE1_ACTIONS[action], sim)
                pf.predict(TABLE1_ACTIONS[action], bumped=info["collided"])
                clean, ids = parts[0].render_with_ids(*p)
                from egoloc.scene_graph import parse
                pf.update(reciprocal_ranks(parts[2].scores(parse(robot.noise(clean, sim, ids)))))
                action = base
            expect[a] += pf.top1() == int(parts[1].classify(p)[0])
    np.testing.assert_array_equal(wins, expect)
    assert wins.sum() > 0


def test_belief_samples_follow_the_filters_weights_and_its_top1(parts):
    """Sampled poses fall in each class as often as its share of the resampling weights (a
    plain sum over particles), and top1_only keeps to the top-1 class's particles."""
    from scipy.stats import chisquare
    ws, places, _ = parts
    pf = RRPF(ws, places, 2000, seed=0)
    pf.reset(np.random.default_rng(9))
    rng = np.random.default_rng(4)
    pf.update(reciprocal_ranks(rng.random(places.n_classes)))
    state = pf.state()
    share = np.bincount(state["cls"], weights=state["score"], minlength=places.n_classes)
    share /= share.sum()
    drawn = places.classify(pf.sample_poses(np.random.default_rng(1), 20_000))
    counts = np.bincount(drawn, minlength=places.n_classes)
    big = share * 20_000 >= 20
    expect = share[big] * 20_000
    assert chisquare(counts[big], expect * counts[big].sum() / expect.sum()).pvalue > 1e-3
    assert counts[share == 0].sum() == 0
    top = places.classify(pf.sample_poses(np.random.default_rng(2), 500, top1_only=True))
    assert set(top.tolist()) == {pf.top1()}


def test_episodes_that_chose_the_fixed_action_are_never_scored(tmp_path, monkeypatch, capsys):
    """A study that would score validation episodes Table 1 used to choose the fixed action is
    refused before any work, the first episode after them is accepted, and the CLI's --skip
    reaches the study's config."""
    from dataclasses import asdict
    from egoloc.experiments.table1 import Table1Config
    from egoloc.fileio import write_json
    write_json(str(tmp_path / "config.json"), asdict(Table1Config(n_val_episodes=40)))
    with pytest.raises(ValueError, match="episodes 0..39 chose the fixed action"):
        headroom.run(HeadroomConfig(n_skip=39), out=str(tmp_path / "out"),
                     table1_dir=str(tmp_path))
    assert not (tmp_path / "out").exists()
    with pytest.raises(FileNotFoundError, match="no best fixed action"):   # past the check
        headroom.run(HeadroomConfig(n_skip=40), out=str(tmp_path / "out"),
                     table1_dir=str(tmp_path))
    seen = []
    monkeypatch.setattr(headroom, "run", lambda cfg, **kw: seen.append(cfg) or "")
    assert main(["headroom", "--skip", "450", "--episodes", "7"]) == 0
    assert (seen[0].n_skip, seen[0].n_episodes) == (450, 7)
    assert main(["headroom", "--skip", "-1"]) == 2 and len(seen) == 1
    assert "--skip: must be an integer in 0.." in capsys.readouterr().err
