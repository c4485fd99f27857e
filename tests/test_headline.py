"""The README's headline claims, on small inputs: a trained planner beats random actions, and
a planner query scans a bounded number of index entries whatever the database size."""
import numpy as np
from scipy.stats import binomtest

from egoloc.episode import Robot
from egoloc.histogram import HistogramClassifier
from egoloc.places import GridPlaces
from egoloc.planners.nnql import NNQPlanner, state_words
from egoloc.rrpf import RRPF
from egoloc.scene_graph import parse


def test_trained_planner_beats_random_actions(presets):
    """ws806 with a semantic-histogram classifier fit on 3,000 clean views. Three of the four
    actions stay put (the same view again adds no evidence), one turns 90 deg (a new view):
    random actions turn a quarter of the time; after 1,000 learning episodes the planner should
    turn far more often and localise better on 300 paired test episodes.

    Seed 0 (the filter and planner streams of egoloc.streams since simulator 6): turns 0.40
    of the time, active 39.0 % against passive 29.7 % (p = 0.0018). Seeds 1 to 3 of the same
    setting: turns 0.47 / 0.52 / 0.43, active - passive +10.4 / +10.3 / +5.7 points, p =
    0.001 / 0.0009 / 0.078: the claim holds on most seeds, not all, and seed 0 turns just above
    the threshold. Before simulator 6 the filter drew the same stream as this test's pose
    sampler (both ``default_rng(0)``); seed 0 then turned 0.36 of the time and this test was
    a strict expected failure: a reseed made it pass, not a change to the planner."""
    ws = presets["ws806"]
    places = GridPlaces(ws)
    poses = ws.sample_free_poses(3000, np.random.default_rng(0))
    clf = HistogramClassifier(places.n_classes).fit([parse(v) for v in ws.render_many(poses)],
                                                    places.classify(poses))
    actions = ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (90.0, 0.0))
    robot = Robot(ws, places, clf, RRPF(ws, places, 1000, seed=0),
                  NNQPlanner(len(actions), places.n_classes, seed=0), None, actions)
    rng = np.random.default_rng(1)
    for i, p in enumerate(ws.sample_free_poses(1000, rng)):
        robot.episode(p, "active", rng, episode_index=i, learn=True)
    test = ws.sample_free_poses(300, np.random.default_rng(2))
    runs = {mode: [robot.episode(p, mode, np.random.default_rng([3, i]))
                   for i, p in enumerate(test)] for mode in ("active", "passive")}
    won = {m: np.array([r.success for r in rs]) for m, rs in runs.items()}
    turns = np.mean([c.action == 3 for r in runs["active"] for c in r.cycles[:-1]])
    assert turns > 0.4, turns                  # random actions turn 0.25 of the time
    a, b = won["active"], won["passive"]
    assert a.mean() >= b.mean() + 0.05, (a.mean(), b.mean())
    n10, n01 = int(np.sum(a & ~b)), int(np.sum(~a & b))
    assert binomtest(n10, n10 + n01).pvalue < 0.01                  # paired McNemar


def test_query_scans_at_most_m_times_cap_entries():
    """However many triplets are stored, a query reads at most M postings of at most P
    entries each: M * P = 128 at the defaults, reached once the postings are full."""
    rng = np.random.default_rng(0)
    n_classes, n_actions = 200, 9
    planner = NNQPlanner(n_actions, n_classes, seed=0)
    m, cap = planner.m, planner.posting_cap
    scanned = []
    for _ in range(3):                                            # 1e3, 2e4 and 6e4 triplets
        n = 1000 if not scanned else 20 * planner.n_items
        n = min(n, 60_000 - planner.n_items)
        planner.add_triplets(rng.random((n, n_classes)), rng.integers(0, n_actions, n),
                             rng.uniform(-1, 1, n))
        lengths = planner.posting_lengths()
        per_query = []
        for _ in range(200):
            query = rng.random(n_classes)
            for a in range(n_actions):
                planner.neighbours(query, a)         # what the query kernel really read
                per_query.append(planner.entries_scanned)
                assert per_query[-1] == lengths[a, state_words(query, m)[0]].sum()
        scanned.append(max(per_query))
        assert max(per_query) <= m * cap
    assert planner.n_items == 60_000
    assert scanned[0] < scanned[-1] == m * cap == 128
