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
    turn more often and localise better on 300 paired test episodes.

    Pooled over the first four seeds, each with its own filter, planner, learning and test
    episodes, as one seed alone is too close to call: seeds 0 / 1 / 2 / 3 turn 0.38 / 0.45 /
    0.46 / 0.40 of the time, active 39.3 / 38.0 / 40.3 / 38.7 % against passive 32.0 / 33.3 /
    30.0 / 32.3 %, paired McNemar p 0.026 / 0.18 / 0.006 / 0.053; pooled 39.1 against 31.9 %,
    p = 1.6e-5. The 0.4 turn bar is the one the single-seed test had (seed 0 of that setting
    turned 0.401); it now holds for the mean, and every seed must turn more than random.
    Before simulator 6 the filter drew the same stream as this test's pose sampler (both
    ``default_rng(0)``), and the single seed turned 0.36 of the time."""
    ws = presets["ws806"]
    places = GridPlaces(ws)
    poses = ws.sample_free_poses(3000, np.random.default_rng(0))
    clf = HistogramClassifier(places.n_classes).fit([parse(v) for v in ws.render_many(poses)],
                                                    places.classify(poses))
    actions = ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (90.0, 0.0))
    turns, won = [], {"active": [], "passive": []}
    for seed in range(4):                 # each seed its own learning and test episodes
        robot = Robot(ws, places, clf, RRPF(ws, places, 1000, seed=seed),
                      NNQPlanner(len(actions), places.n_classes, seed=seed), None, actions)
        rng = np.random.default_rng([1, seed])
        for i, p in enumerate(ws.sample_free_poses(1000, rng)):
            robot.episode(p, "active", rng, episode_index=i, learn=True)
        test = ws.sample_free_poses(300, np.random.default_rng([2, seed]))
        for mode in won:
            runs = [robot.episode(p, mode, np.random.default_rng([3, seed, i]))
                    for i, p in enumerate(test)]
            won[mode] += [r.success for r in runs]
            if mode == "active":
                turns.append(np.mean([c.action == 3 for r in runs for c in r.cycles[:-1]]))
    assert min(turns) > 0.25 and np.mean(turns) > 0.4, turns   # random: 0.25 of the time
    a, b = np.array(won["active"]), np.array(won["passive"])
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
