import math

import numpy as np
import pytest

from egoloc.experiments.common import mcnemar_p
from egoloc.episode import TABLE1_ACTIONS
from egoloc.experiments.policy_study import BlindPlanner, StudyConfig, policies
from egoloc.planners import FixedAction
from egoloc.planners import NNQPlanner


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


def plain_mcnemar_p(x, y):
    """Exact two-sided McNemar p written out from the discordant pairs: twice the smaller
    binomial(b + c, 1/2) tail, at most 1; an independent reference for ``mcnemar_p``."""
    b, c = sum(1 for u, v in zip(x, y) if u and not v), sum(1 for u, v in zip(x, y) if v and not u)
    n = b + c
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2 ** n)


def test_every_policy_of_the_config_is_studied_once():
    cfg = StudyConfig(m_values=(2, 5), cap_values=(32, 128))
    names = policies(cfg)
    assert len(names) == len(set(names))
    assert {"M=2", "M=5", "P=32", "P=128", "table1", "passive", "single", "blind"} <= set(names)
    assert {n for n in names if n.startswith("always ")} == {f"always {a}" for a in range(len(TABLE1_ACTIONS))}


def test_summary_tests_every_policy_against_passive_and_the_table1_planner(tmp_path):
    import json
    from egoloc.experiments.policy_study import write_reports
    cfg = StudyConfig(classifiers=("gcn",), n_val_episodes=40)
    rng = np.random.default_rng(0)
    results = [{"classifier": "gcn", "policy": name,
                "success": (rng.random(40) < 0.2 + 0.02 * i).tolist(),
                "action_counts": [1] * 9, "mean_q_gap": None}
               for i, name in enumerate(policies(cfg))]
    text = write_reports(results, cfg, str(tmp_path))
    saved = json.loads((tmp_path / "results.json").read_text())["summary"]["gcn"]
    by = {r["policy"]: np.array(r["success"]) for r in results}
    for name, row in saved.items():
        assert row["p_vs_passive"] == pytest.approx(plain_mcnemar_p(by[name], by["passive"]))
        assert row["p_vs_table1"] == pytest.approx(plain_mcnemar_p(by[name], by["table1"]))
        assert row["top1"] == 100 * by[name].mean()
    assert saved["table1"]["p_vs_table1"] == 1.0
    assert "p vs Table 1 planner" in text and (tmp_path / "study.md").read_text() == text
