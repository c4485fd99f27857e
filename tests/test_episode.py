import numpy as np
import pytest

from egoloc.episode import TABLE1_ACTIONS, Robot
from egoloc.planners import NNQPlanner
from egoloc.rrpf import RRPF
from egoloc.workspace import SegmentationNoise


@pytest.fixture(scope="module")
def robot_parts(presets, perceived_histogram):
    """ws806 with a histogram classifier fitted on 600 perceived views."""
    ws = presets["ws806"]
    return (ws, *perceived_histogram(ws, 600))


def make_robot(parts, seed=0):
    ws, places, clf = parts
    return Robot(ws, places, clf, RRPF(ws, places, 2000, seed=seed),
                 NNQPlanner(len(TABLE1_ACTIONS), places.n_classes, seed=seed),
                 SegmentationNoise(), TABLE1_ACTIONS)


def run(robot, mode, n=6, learn=False):
    starts = robot.ws.sample_free_poses(n, np.random.default_rng(5))
    return [robot.episode(p, mode, np.random.default_rng([3, i]), i, learn=learn)
            for i, p in enumerate(starts)]


def test_same_seed_gives_identical_episodes(robot_parts):
    a = run(make_robot(robot_parts), "active", learn=True)
    b = run(make_robot(robot_parts), "active", learn=True)
    for ea, eb in zip(a, b):
        assert ea.reward == eb.reward
        for ca, cb in zip(ea.cycles, eb.cycles):
            np.testing.assert_array_equal(ca.pose, cb.pose)
            assert (ca.top1, ca.action) == (cb.top1, cb.action)


def test_episode_lengths_rewards_and_learning(robot_parts):
    robot = make_robot(robot_parts)
    for mode, length in (("active", 4), ("passive", 4), ("single", 1)):
        for ep in run(robot, mode, learn=mode == "active"):
            assert len(ep.cycles) == length
            last = ep.cycles[-1]
            assert ep.reward == (1.0 if last.top1 == last.true_class else -1.0)
            assert last.action == -1 and all(0 <= c.action < 9 for c in ep.cycles[:-1])
            assert robot.ws.is_free(last.pose[0], last.pose[1])
    # 6 learning episodes x 3 transitions, each stored as one triplet
    assert robot.planner.n_items == 18


def test_bad_mode_is_refused(robot_parts):
    with pytest.raises(ValueError, match="active, passive, single"):
        make_robot(robot_parts).episode(np.zeros(3), "greedy", np.random.default_rng(0))


def test_an_episode_replays_alike_whatever_ran_before(robot_parts):
    """Table 1's pairing: a test episode depends only on its own rng, not on history."""
    robot = make_robot(robot_parts)
    start = robot.ws.sample_free_poses(1, np.random.default_rng(9))[0]
    first = robot.episode(start, "passive", np.random.default_rng(77), record=True)
    run(robot, "passive")                                    # unrelated episodes in between
    again = robot.episode(start, "passive", np.random.default_rng(77), record=True)
    assert [c.top1 for c in first.cycles] == [c.top1 for c in again.cycles]
    for a, b in zip(first.cycles, again.cycles):
        np.testing.assert_array_equal(a.particles, b.particles)


def test_the_recorded_pose_estimate_and_its_errors_match_a_plain_reference(robot_parts):
    import math
    robot = make_robot(robot_parts)
    for i, start in enumerate(robot.ws.sample_free_poses(4, np.random.default_rng(9))):
        end = robot.episode(start, "passive", np.random.default_rng([4, i])).cycles[-1]
        st = robot.pf.state()                 # the filter as it was at the last viewpoint
        mine = st["cls"] == end.top1
        w = st["score"][mine] if st["score"][mine].sum() > 0 else np.ones(mine.sum())
        x = sum(wi * xi for wi, xi in zip(w, st["x"][mine])) / w.sum()
        y = sum(wi * yi for wi, yi in zip(w, st["y"][mine])) / w.sum()
        th = math.atan2(sum(w * st["s"][mine]), sum(w * st["c"][mine])) % (2 * math.pi)
        assert end.estimate == pytest.approx((x, y, th), abs=1e-9)
        assert end.position_error == pytest.approx(math.dist((x, y), end.pose[:2]))
        dh = math.degrees(abs(th - end.pose[2])) % 360
        assert end.heading_error == pytest.approx(min(dh, 360 - dh), abs=1e-9)
    middle = robot.episode(start, "passive", np.random.default_rng(3)).cycles[1]
    with pytest.raises(ValueError, match="record=True"):
        middle.position_error
    recorded = robot.episode(start, "passive", np.random.default_rng(3), record=True).cycles
    assert all(len(c.estimate) == 3 for c in recorded)
    assert recorded[-1].estimate == robot.episode(start, "passive", np.random.default_rng(3)
                                                  ).cycles[-1].estimate
