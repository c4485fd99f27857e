"""The particle-free fusion of egoloc.experiments.fusion against plain references."""
import numpy as np
import pytest

from egoloc.experiments import fusion


def test_fuse_sums_each_view_at_the_bin_the_turns_carry_it_to():
    rng = np.random.default_rng(0)
    n_views, n_cells, n_bins, shift = 4, 5, 12, 3
    evidence = rng.normal(size=(n_views, n_cells * n_bins))
    fused = fusion.fuse(evidence, shift, n_bins)
    for cell in range(n_cells):
        for b in range(n_bins):
            # final bin b was bin b - shift * (L - 1 - t) at view t
            plain = sum(evidence[t, cell * n_bins + (b - shift * (n_views - 1 - t)) % n_bins]
                        for t in range(n_views))
            assert fused[cell * n_bins + b] == pytest.approx(plain, abs=1e-12)


def test_the_temperature_fit_recovers_the_temperature_that_drew_the_classes():
    rng = np.random.default_rng(1)
    logits = rng.normal(scale=3.0, size=(20_000, 30))
    p = np.exp(fusion.log_softmax(logits, 2.5))
    y = (p.cumsum(axis=1) > rng.random((len(p), 1))).argmax(axis=1)   # one draw per row
    assert fusion.fit_temperature(logits, y) == pytest.approx(2.5, rel=0.05)
    # classes outside every place (-1) are left out of the fit
    assert fusion.fit_temperature(logits, np.where(np.arange(len(y)) % 3, y, -1)) == \
        pytest.approx(2.5, rel=0.07)


def test_analyse_credits_each_estimator_and_sorts_the_filters_errors():
    n_cells, n_bins, shift, n_views, n = 4, 12, 3, 4, 40
    k = n_cells * n_bins
    rng = np.random.default_rng(2)
    start = rng.integers(0, k, n)
    truth = np.array([[(s // n_bins) * n_bins + (s % n_bins + shift * t) % n_bins
                       for t in range(n_views)] for s in start])
    scores = rng.normal(scale=0.1, size=(n, n_views, k))
    scores[np.arange(n)[:, None], np.arange(n_views)[None, :], truth] += 5.0
    final = truth[:, -1]
    one_off = (final // n_bins) * n_bins + (final % n_bins + 1) % n_bins
    rrpf = truth.copy()
    rrpf[: n // 2, -1] = one_off[: n // 2]           # half the filter's answers one bin off
    success, errors, temperatures, moved = fusion.analyse(scores, truth, rrpf, shift, n_bins)
    assert success["rrpf"].mean() == 0.5
    assert success["paper's rule, no particles"].all() and success["Bayes, no particles"].all()
    assert errors == {"right cell, one heading bin off": 1.0, "right cell, further off": 0.0,
                      "another cell": 0.0}
    assert moved == 0.0 and len(temperatures) == 2
    # another pooling of the filter's particles is scored beside it
    success = fusion.analyse(scores, truth, rrpf, shift, n_bins, {"particle mass": final})[0]
    assert success["rrpf, particle mass"].all() and list(success)[:2] == [
        "rrpf", "rrpf, particle mass"]


def test_the_poolings_count_particles_or_sum_their_scores():
    cls = np.array([0, 0, 0, 1, 2, 2, -1, -1, -1, -1])
    score = np.array([1.0, 1.0, 1.0, 5.0, 2.0, 2.5, 9.0, 9.0, 9.0, 9.0])
    assert fusion.pooled_top1(cls, score, 4, "particle mass") == 0     # three particles
    assert fusion.pooled_top1(cls, score, 4, "score sum") == 1         # 5.0 against 4.5, 3.0


def test_a_drive_is_refused_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="turn in place"):
        fusion.run(fusion.FusionConfig(action=0), out=str(tmp_path / "f"))
    assert not (tmp_path / "f").exists()


def test_calibration_against_figures_worked_by_hand():
    p = np.array([[0.5, 0.5, 0.0], [0.9, 0.1, 0.0], [0.0, 0.0, 1.0]])
    truth = np.array([0, 1, 2])
    c = fusion.calibration(p, truth, n_bins=10)
    assert c["nll"] == pytest.approx((-np.log(0.5) - np.log(0.1) - np.log(1.0)) / 3)
    assert c["mass_on_true"] == pytest.approx((0.5 + 0.1 + 1.0) / 3)
    # top-1 confidences 0.5 (right: argmax ties to class 0), 0.9 (wrong), 1.0 (right), each
    # alone in its bin: |0.5 - 1| + |0.9 - 0| + |1 - 1|, each weighing a third
    assert c["ece"] == pytest.approx((0.5 + 0.9 + 0.0) / 3)
    assert c["entropy"] == pytest.approx((np.log(2) + -(0.9 * np.log(0.9) + 0.1 * np.log(0.1)))
                                         / 3)
    # a true class with no mass costs the floor, not infinity
    assert fusion.calibration(np.array([[1.0, 0.0]]), np.array([1]))["nll"] == \
        pytest.approx(-np.log(1e-6))


def test_a_distribution_with_no_mass_reads_as_uniform_and_mass_counts_particles():
    c = fusion.calibration(np.array([[0.0, 0.0, 0.0, 0.0]]), np.array([2]))
    assert c["mass_on_true"] == pytest.approx(0.25) and c["nll"] == pytest.approx(np.log(4))
    cls = np.array([0, 0, 3, -1, 3, 3])
    assert fusion.particle_mass(cls, 5).tolist() == [2 / 6, 0, 0, 3 / 6, 0]


def test_random_actions_calibrate_both_filters_at_every_viewpoint(presets, perceived_histogram,
                                                                  tmp_path):
    """A small run of egoloc fusion --policy random on Table 1's robot: the same views and
    actions for both filters, calibration by viewpoint recounted from the recorded states."""
    import json
    import os
    from egoloc import classifiers
    ws = presets["ws806"]
    _, clf = perceived_histogram(ws, 300)
    root = str(tmp_path / "train")
    path = classifiers.model_path("ws806", "histogram", root=root)
    os.makedirs(os.path.dirname(path))
    clf.save(path, classifiers.provenance("ws806", "grid", "none"))
    cfg = fusion.FusionConfig("ws806", "histogram", n_episodes=8, policy="random")
    assert fusion.default_out(cfg) == os.path.join("runs", "fusion", "ws806-histogram-random")
    r = fusion.record_episodes(cfg, root)
    assert r["rrpf_states"].shape == r["bayes_states"].shape == (8, 4, clf.n_classes)
    np.testing.assert_allclose(r["bayes_states"].sum(axis=2), 1.0)     # a posterior
    assert np.all(r["rrpf_mass"].sum(axis=2) <= 1.0 + 1e-12)
    by_view = fusion.calibration_by_viewpoint(r)
    assert list(by_view) == list(fusion.READINGS) and all(len(v) == 4 for v in by_view.values())
    t, inside = 2, r["truth"][:, 2] >= 0
    y = r["truth"][inside, 2]
    assert by_view["Bayesian particle filter"][t]["mass_on_true"] == pytest.approx(
        float(np.mean(r["bayes_states"][inside, t][np.arange(len(y)), y])))
    out = str(tmp_path / "f")
    fusion.run(cfg, out=out, runs_root=root)
    saved = json.load(open(os.path.join(out, "fusion.json")))
    assert set(saved["top1"]) == {"rrpf", "Bayesian particle filter"}
    assert len(saved["calibration_by_viewpoint"]["RRPF, particle mass"]) == 4
    assert os.path.exists(os.path.join(out, "reliability.png"))


def test_an_unknown_policy_is_refused():
    with pytest.raises(ValueError, match="policy must be one of fixed, random"):
        fusion.FusionConfig(policy="spin")


def test_the_variant_is_chosen_on_the_even_episodes_and_scored_on_the_odd():
    final = np.zeros(8, int)
    # "a" right on every even episode and no odd one; "b" right on half of each
    top = {"paper": np.array([0, 1, 1, 1, 0, 1, 1, 1]),
           "a": np.array([0, 1, 0, 1, 0, 1, 0, 1]),
           "b": np.array([0, 0, 1, 1, 0, 0, 1, 1])}
    reference = np.array([1, 1, 1, 1, 1, 1, 1, 1], bool)
    v = fusion.choose_variant(top, final, reference)
    assert v["chosen"] == "a"
    assert v["table"]["a"] == {"even": 100.0, "odd": 0.0}
    assert v["table"]["b"] == {"even": 50.0, "odd": 50.0}
    assert v["odd_minus_reference"] == -100.0 and v["reference_odd"] == 100.0
