"""The trained planner that improves on the best fixed action (egoloc.planners.improved)."""
import numpy as np
import pytest
from scipy.stats import chisquare

from egoloc.fileio import ArtifactError
from egoloc.planners.improved import (PREFIX_BASE, ImprovedPlanner, PlaceTable, Trees,
                                      _Deviation, design, follows_base_after, seen_turns)

ACTIONS = ((0.0, 0.0), (90.0, 0.0), (-90.0, 0.0))


def test_trees_predict_as_scikit_learn():
    from sklearn.ensemble import HistGradientBoostingRegressor
    rng = np.random.default_rng(0)
    x = design(rng.random((3000, 5)), rng.integers(-1, 3, 3000), 3, rng.integers(0, 3, 3000))
    y = np.sin(4 * x[:, 0]) + x[:, 1] * x[:, -1] + rng.normal(0, 0.1, 3000)
    model = HistGradientBoostingRegressor(max_iter=50, random_state=0).fit(x, y)
    rows = design(rng.random((500, 5)), rng.integers(-1, 3, 500), 3)
    np.testing.assert_allclose(Trees.of(model).predict(rows), model.predict(rows), rtol=0,
                               atol=1e-12)


def test_seen_turns_match_a_plain_walk():
    rng = np.random.default_rng(1)
    rotations = np.array([0.0, 30.0, -90.0, 180.0])
    actions = rng.integers(0, 4, (50, 3))
    for t in range(4):
        got = seen_turns(rotations, actions, t)
        for i in range(50):
            headings = np.concatenate([[0.0], np.cumsum(rotations[actions[i, :t]])])
            np.testing.assert_allclose(got[i], headings - headings[-1])


def _play(seed, n, n_actions=3, base=1, n_decisions=3):
    behaviour = _Deviation(n_actions, base, n_decisions, seed)
    for i in range(n):
        behaviour.begin_episode(i)
        for _ in range(n_decisions + 1):          # an episode's last view asks nothing, but
            behaviour.act(np.zeros(4), i)         # one more act must still give the base
    return np.array(behaviour.actions), np.array(behaviour.taus)


def test_the_behaviour_deviates_uniformly_after_a_random_prefix_and_replays():
    actions, tau = _play(0, 12000)
    rows = np.arange(len(tau))
    # tau uniform over the decisions; the action at tau uniform over the actions
    assert chisquare(np.bincount(tau, minlength=3) + 0.0).pvalue > 1e-3
    at_tau = actions[rows, tau]
    assert chisquare(np.bincount(tau * 3 + at_tau, minlength=9) + 0.0).pvalue > 1e-3
    # after tau the base action, always
    after = np.arange(4) > tau[:, None]
    assert np.all(actions[after] == 1)
    # before tau: the base with probability PREFIX_BASE + (1 - PREFIX_BASE) / A, the other
    # actions equally often, so that the previous action varies at every later decision
    before = actions[np.arange(4) < tau[:, None]]
    counts = np.bincount(before, minlength=3)
    p_base = PREFIX_BASE + (1 - PREFIX_BASE) / 3
    expected = len(before) * np.array([(1 - p_base) / 2, p_base, (1 - p_base) / 2])
    assert chisquare(counts, expected).pvalue > 1e-3
    again, tau_again = _play(0, 100)
    np.testing.assert_array_equal(actions[:100], again)
    np.testing.assert_array_equal(tau[:100], tau_again)
    assert not np.array_equal(actions[:100], _play(1, 100)[0])


def _planted(n, rng, base=0):
    """Deviation episodes of 2 decisions over 6 classes whose success is 0.5, or 0.8 when
    action 2 is taken at decision 1 while class 3 leads."""
    states = rng.random((n, 2, 6))
    tau, dev = rng.integers(0, 2, n), rng.integers(0, 3, n)
    actions = np.full((n, 2), base)
    prefix = (tau == 1) & (rng.random(n) < 0.5)
    actions[prefix, 0] = rng.integers(0, 3, prefix.sum())
    actions[np.arange(n), tau] = dev
    good = (actions[:, 1] == 2) & (states[:, 1].argmax(axis=1) == 3)
    return states, actions, rng.random(n) < np.where(good, 0.8, 0.5)


def test_the_rows_of_a_decision_are_the_episodes_that_follow_the_base_after_it():
    rng = np.random.default_rng(4)
    actions = np.where(rng.random((500, 3)) < 0.6, 1, rng.integers(0, 3, (500, 3)))
    for t in range(3):
        plain = [all(a == 1 for a in episode[t + 1:]) for episode in actions.tolist()]
        np.testing.assert_array_equal(follows_base_after(actions, 1, t), plain)
    assert follows_base_after(actions, 1, 2).all()        # nothing after the last decision


def test_fit_refuses_misshapen_episodes():
    states, actions, success = _planted(200, np.random.default_rng(4))
    with pytest.raises(ValueError, match="outcomes"):
        ImprovedPlanner(ACTIONS, _table(), base=0).fit(states, actions, success[:-1])


def _table():
    rng = np.random.default_rng(5)
    return PlaceTable(np.column_stack([rng.random((6, 2)) * 10, rng.random(6) * 6]),
                      np.ones((6, 3)))


def test_fit_finds_a_planted_better_action_and_keeps_the_base_elsewhere():
    """A +0.3 gain planted in one situation, found from 12,000 episodes; margin 0.1 (at the
    default 0.05 the fitted noise leaves the base action in about 15 % of the other cases
    here, the planner's known weakness on few episodes)."""
    rng = np.random.default_rng(2)
    planner = ImprovedPlanner(ACTIONS, _table(), base=0, margin=0.1).fit(*_planted(12000, rng))
    probe = rng.random((400, 6))
    lead3 = probe.argmax(axis=1) == 3
    chosen = []
    for scores in probe:
        planner.begin_episode(0)
        planner._taken = [0]                      # at decision 1, after the base action
        chosen.append(planner.act(scores, 0))
    chosen = np.array(chosen)
    assert np.mean(chosen[lead3] == 2) > 0.9
    assert np.mean(chosen[~lead3] == 0) > 0.9
    # at decision 0 no action is better: the margin keeps the base
    first = [(planner.begin_episode(0), planner.act(s, 0))[1] for s in probe]
    assert np.mean(np.array(first) == 0) > 0.9


def test_fit_learns_a_gain_that_needs_an_earlier_deviation():
    """A +0.3 gain for action 2 at decision 1 only after action 1 at decision 0: learnable
    only from episodes whose prefix left the base action (the random prefix)."""
    rng = np.random.default_rng(6)
    states, actions, _ = _planted(12000, rng)
    good = (actions[:, 1] == 2) & (actions[:, 0] == 1)
    success = rng.random(len(actions)) < np.where(good, 0.8, 0.5)
    planner = ImprovedPlanner(ACTIONS, _table(), base=0, margin=0.1).fit(states, actions, success)
    chosen = {}
    for prev in (0, 1):
        chosen[prev] = []
        for scores in rng.random((200, 6)):
            planner.begin_episode(0)
            planner._taken = [prev]
            chosen[prev].append(planner.act(scores, 0))
    assert np.mean(np.array(chosen[1]) == 2) > 0.9
    assert np.mean(np.array(chosen[0]) == 0) > 0.9


def test_save_load_round_trip_and_a_damaged_file_is_refused(tmp_path):
    rng = np.random.default_rng(3)
    planner = ImprovedPlanner(ACTIONS, _table(), base=0).fit(*_planted(3000, rng))
    path = tmp_path / "p.npz"
    planner.save(path, {"workspace": "toy"})
    back = ImprovedPlanner.load(path, {"workspace": "toy"})
    assert back.get_params() == planner.get_params() and len(back.models) == 2
    for scores in rng.random((20, 6)):
        for taken in ([], [1]):                  # every decision's model
            np.testing.assert_array_equal(back.q_values(scores, taken),
                                          planner.q_values(scores, taken))
    episodes = rng.random((30, 2, 6))
    acted = [[(p.begin_episode(i), [p.act(s, i) for s in ep])[1] for i, ep in
              enumerate(episodes)] for p in (planner, back)]
    assert acted[0] == acted[1]
    with pytest.raises(ArtifactError):
        ImprovedPlanner.load(path, {"workspace": "other"})
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(ArtifactError):
        ImprovedPlanner.load(path)


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="base action"):
        ImprovedPlanner(ACTIONS, _table(), base=3)
    with pytest.raises(ValueError, match="margin"):
        ImprovedPlanner(ACTIONS, _table(), base=0, margin=-0.1)
