"""The look-ahead planner: its action values against a plain transcription of their
definition, its tie rule, its file, and that it localises better than random actions."""
import numpy as np
import pytest

from egoloc import streams, workspace
from egoloc.episode import TABLE1_ACTIONS, Robot
from egoloc.experiments.common import mcnemar_p
from egoloc.fileio import ArtifactError
from egoloc.histogram import HistogramClassifier
from egoloc.places import GridPlaces
from egoloc.planners import LookAheadPlanner, Planner
from egoloc.planners.base import greedy_action
from egoloc.planners.lookahead import TIE, farthest_points, held_out_scores
from egoloc.rrpf import RRPF, reciprocal_ranks
from egoloc.scene_graph import parse
from egoloc.workspace import SegmentationNoise

TINY = dict(n_hypotheses=5, n_samples=3, n_views=4, top_k=5)


@pytest.fixture(scope="module")
def tiny():
    """A 3 x 3-cell apartment (108 classes), 400 training poses with random classifier
    scores (no ties), and its planner."""
    ws = workspace.generate(7, 3, 3)
    places = GridPlaces(ws)
    rng = np.random.default_rng(0)
    poses = ws.sample_free_poses(400, rng)
    scores = rng.random((400, places.n_classes))
    planner = LookAheadPlanner.build(ws, places, None, poses, None, TABLE1_ACTIONS, scores,
                                     **TINY)
    return ws, places, poses, scores, planner


def brute_force_values(ws, places, poses, scores, samples, state, n_hypotheses, n_views,
                       top_k, heading_scale):
    """Q(a) of the module docstring by plain loops: hypotheses, their samples (``samples``,
    a list of pose lists per class), each action's drive, the nearest stored views of the
    class reached, and the filter's top-1 after each such view."""
    k = places.n_classes
    harmonic = sum(1.0 / r for r in range(1, k + 1))
    y = places.classify(poses)

    def predicted_rr(v):                      # the view's rr, its top_k kept, a tail elsewhere
        rr = reciprocal_ranks(scores[v])
        kept = np.argsort(-rr, kind="stable")[:top_k]
        out = np.full(k, (harmonic - rr[kept].sum()) / (k - top_k))
        out[kept] = rr[kept]
        return out

    def distance(p, q):
        return ((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 + heading_scale ** 2 * (
            (np.cos(p[2]) - np.cos(q[2])) ** 2 + (np.sin(p[2]) - np.sin(q[2])) ** 2))

    hyps = [c for c in np.argsort(-state, kind="stable")[:n_hypotheses] if state[c] > 0]
    total = sum(state[h] for h in hyps)
    values = []
    for action in TABLE1_ACTIONS:
        subs = []                             # (prior score, probability, class reached, pose)
        for h in hyps:
            for pose in samples[h]:
                moved = ws.step(pose, action)[0]
                subs.append((state[h], state[h] / total / len(samples[h]),
                             int(places.classify(moved)[0]), moved))
        value = 0.0
        for _, prob, true, moved in subs:
            members = [v for v in range(len(poses)) if y[v] == true]
            near = sorted(members, key=lambda v: distance(poses[v], moved))[:n_views]
            views = [predicted_rr(v) for v in near] or [np.full(k, harmonic / k)]
            for o in views:
                fused = {}
                for prior, _, c, _ in subs:
                    fused[c] = max(fused.get(c, -np.inf), prior + o[c])
                others = [u for c, u in fused.items() if c != true]
                if all(u <= fused[true] + TIE for u in others):
                    value += prob / len(views) / (1 + sum(u >= fused[true] - TIE for u in others))
        values.append(value)
    return np.array(values)


def test_action_values_equal_a_brute_force_expectation(tiny):
    ws, places, poses, scores, planner = tiny
    rng = np.random.default_rng(1)
    samples = [planner.sample_poses[c, :planner.n_samples_of[c]] for c in range(places.n_classes)]
    states = []
    for _ in range(6):
        s = rng.random(places.n_classes)
        s[rng.random(places.n_classes) < 0.9] = 0.0
        states.append(s)
    tied = np.zeros(places.n_classes)
    tied[[3, 40, 41, 77, 90]] = [2.0, 1.0, 1.0, 1.0, 0.5]    # hypotheses of equal score
    alone = np.zeros(places.n_classes)                       # one hypothesis, one sample:
    alone[np.flatnonzero(planner.n_samples_of == 1)[0]] = 1.0  # it always wins
    states += [tied, alone, reciprocal_ranks(scores[5]), 0.01 * rng.random(places.n_classes)]
    for s in states:
        want = brute_force_values(ws, places, poses, scores, samples, s, TINY["n_hypotheses"],
                                  TINY["n_views"], TINY["top_k"], planner.heading_scale)
        np.testing.assert_allclose(planner.action_values(s), want, rtol=0, atol=1e-12)
    assert len(set(np.round(planner.action_values(states[0]), 12))) > 3   # actions differ
    np.testing.assert_array_equal(planner.action_values(alone), 1.0)
    np.testing.assert_array_equal(planner.action_values(np.zeros(places.n_classes)), 0.0)


def test_samples_are_spread_training_poses_of_their_class(tiny):
    ws, places, poses, scores, planner = tiny
    y = places.classify(poses)
    for c in range(places.n_classes):
        mine = poses[y == c]
        got = planner.sample_poses[c, :planner.n_samples_of[c]]
        assert len(got) == min(max(len(mine), 1), TINY["n_samples"])
        if len(mine):
            assert all((np.abs(mine - p).max(1) == 0).any() for p in got)
        else:
            np.testing.assert_array_equal(got, places.class_centres()[c:c + 1])
    line = np.array([[0.0], [1.0], [2.0], [3.0], [10.0]])     # mean 3.2
    assert farthest_points(line, 3).tolist() == [3, 4, 0]


def test_ties_are_drawn_from_the_episode_stream_and_replay(tiny):
    planner = tiny[4]
    k = planner.n_classes
    no_hypothesis = np.zeros(k)                        # every action ties at 0
    n = len(planner.actions)

    def actions_of(episode, state, count=30):
        planner.begin_episode(episode)
        return [planner.act(state, episode) for _ in range(count)]

    seven = actions_of(7, no_hypothesis)
    rng = streams.generator(planner.seed, "planner_ties", 7)
    assert seven == [greedy_action(np.zeros(n), rng) for _ in range(30)]
    assert len(set(seven)) > 3                         # random, not the lowest index
    assert actions_of(8, no_hypothesis) != seven
    assert actions_of(7, no_hypothesis) == seven       # whatever ran before
    state = np.random.default_rng(2).random(k)
    q = planner.action_values(state)
    assert (q == q.max()).sum() == 1
    assert actions_of(7, state, 3) == [int(np.argmax(q))] * 3
    assert isinstance(planner, Planner)


def test_save_load_round_trip(tiny, tmp_path):
    planner = tiny[4]
    path = str(tmp_path / "lookahead.npz")
    checksum = planner.save(path, {"classifier_checksum": "abc"})
    back = LookAheadPlanner.load(path, expect={"classifier_checksum": "abc"})
    assert back.checksum_ == checksum and back.get_params() == planner.get_params()
    state = np.random.default_rng(3).random(planner.n_classes)
    np.testing.assert_array_equal(back.action_values(state), planner.action_values(state))
    with pytest.raises(ArtifactError):
        LookAheadPlanner.load(path, expect={"classifier_checksum": "other"})


def test_held_out_scores_come_from_the_other_folds(synthetic_places):
    maps, y = synthetic_places
    fitted = []

    def fit(m, labels):
        fitted.append(len(m))
        return HistogramClassifier(6).fit(m, labels)

    got = held_out_scores(fit, maps, y, folds=3)
    assert fitted == [200, 200, 200]
    second = [m for i, m in enumerate(maps) if i % 3 != 1]
    want = HistogramClassifier(6).fit(second, y[np.arange(300) % 3 != 1]).scores_batch(maps[1::3])
    np.testing.assert_array_equal(got[1::3], want)


def test_look_ahead_localises_better_than_random_actions(presets):
    """ws806, a 1-NN histogram classifier (``"nearest"``: this test's size was set with it;
    the logistic default gains +2.5 points here, not asserted) fit on 3,000 perceived views,
    the planner's map from held-out scores of those views; 200 paired episodes (own streams), 4 cycles of Table 1's
    actions, 2,000 particles. With 9 views per class the map is sparse and the gain a few
    points: the margin is asserted, the paired McNemar p (reported by a failure) is not
    expected below 0.05 at this size (the validation runs at 20,000 views are)."""
    ws = presets["ws806"]
    places = GridPlaces(ws)
    poses = ws.sample_free_poses(3000, np.random.default_rng(0))
    views, ids = ws.render_many(poses, True)
    noise, rng = SegmentationNoise(), np.random.default_rng(1)
    maps = [parse(noise(v, rng, i)) for v, i in zip(views, ids)]
    y = places.classify(poses)

    def fit(m, labels):
        return HistogramClassifier(places.n_classes, "nearest").fit(m, labels)

    clf = fit(maps, y)
    planner = LookAheadPlanner.build(ws, places, clf, poses, maps, TABLE1_ACTIONS,
                                     held_out_scores(fit, maps, y))
    robot = Robot(ws, places, clf, RRPF(ws, places, 2000, seed=0), planner, noise,
                  TABLE1_ACTIONS, 4)
    starts = ws.sample_free_poses(200, np.random.default_rng(2))
    won = {mode: np.array([robot.episode(p, mode, np.random.default_rng([3, i]),
                                         episode_index=i).success
                           for i, p in enumerate(starts)]) for mode in ("active", "passive")}
    a, b = won["active"], won["passive"]
    assert a.mean() >= b.mean() + 0.04, (a.mean(), b.mean(), mcnemar_p(a, b))
