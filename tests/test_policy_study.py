import numpy as np

from egoloc.experiments.common import mcnemar_p
from egoloc.experiments.policy_study import BlindPlanner, FixedAction, StudyConfig, policies
from egoloc.planner import NNQPlanner


def test_mcnemar_exact_small_example():
    a = np.array([True] * 5 + [False] * 5)
    b = np.zeros(10, bool)
    assert mcnemar_p(a, b) == 2 / 32           # 5 discordant pairs, all one way
    assert mcnemar_p(a, a) == 1.0
    b[5:8] = True                              # 5 against 3
    assert abs(mcnemar_p(a, b) - 2 * (1 + 8 + 28 + 56) / 256) < 1e-12


def test_blind_planner_ignores_the_state_and_learns_the_best_action():
    blind = BlindPlanner(NNQPlanner(3, 20, m=1, seed=0))
    rng = np.random.default_rng(0)
    for _ in range(300):                        # action 2 always right, whatever the state
        a = int(rng.integers(3))
        blind.update(rng.random(20), a, 1.0 if a == 2 else -1.0, None, True)
    qs = [blind.q_values(rng.random(20)) for _ in range(5)]
    assert all(np.array_equal(q, qs[0]) for q in qs)
    assert [blind.act(rng.random(20), 10 ** 6) for _ in range(5)] == [2] * 5
    assert FixedAction(4).act(None, 0) == 4


def test_every_policy_is_named_once():
    names = policies(StudyConfig())
    assert len(names) == len(set(names)) == 2 + 9 + 1 + 2 + 1 + 1
