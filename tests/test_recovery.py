"""Recovery remedies of the filter, off by default: ESS-gated resampling and augmented-MCL
particle injection, checked against plain recomputations of what they decide."""
import math

import numpy as np
import pytest

from egoloc.places import GridPlaces
from egoloc.rrpf import RRPF, reciprocal_ranks


@pytest.fixture(scope="module")
def places(ws801):
    return GridPlaces(ws801)


def views(places, n, seed):
    rng = np.random.default_rng(seed)
    return [reciprocal_ranks(rng.standard_normal(places.n_classes)) for _ in range(n)]


def plain_ess(scores):
    total = sum(scores)
    return total * total / sum(s * s for s in scores)


def test_a_gate_of_one_resamples_exactly_like_the_paper_filter(ws801, places):
    paper, gated = RRPF(ws801, places, 3000, seed=2), RRPF(ws801, places, 3000, seed=2,
                                                            min_ess=1.0)
    for rr in views(places, 5, 0):
        for pf in (paper, gated):
            pf.update(rr)
            pf.predict((30.0, 0.5))
        a, b = paper.state(), gated.state()
        for key in a:
            np.testing.assert_allclose(a[key], b[key], atol=1e-12)
    assert gated.n_resampled == 5


def test_the_gate_resamples_only_below_the_effective_sample_size(ws801, places):
    pf = RRPF(ws801, places, 2000, seed=3, min_ess=0.5)
    for rr in views(places, 8, 1):
        before = pf.state()
        alive = before["cls"] >= 0
        fused = [s + (rr[k] if ok else 0.0) for s, k, ok in zip(before["score"], before["cls"],
                                                                 alive)]
        weights = [f if ok else 0.0 for f, ok in zip(fused, alive)]
        resample = plain_ess(weights) < 0.5 * pf.n
        n_before = pf.n_resampled
        pf.update(rr)
        after = pf.state()
        assert (pf.n_resampled > n_before) == resample
        if not resample:                       # kept: same particles, scores fused
            np.testing.assert_array_equal(after["x"], before["x"])
            np.testing.assert_allclose(after["score"], fused, atol=1e-12)
        pf.predict((0.0, 0.5))
    assert 0 < pf.n_resampled < 8              # both branches were taken


def test_injection_follows_the_slow_and_fast_averages(ws801, places):
    slow, fast = 0.05, 0.5
    pf = RRPF(ws801, places, 4000, seed=4, recovery_alpha=(slow, fast))
    true = places.classify(np.array([[5.0, 3.0, 0.3]]))[0]
    good = np.full(places.n_classes, 1e-3)
    good[true] = 1.0                           # views that agree with one class ...
    bad = np.full(places.n_classes, 1e-3)      # ... then views that agree with none
    w_slow = w_fast = 0.0
    injected = []
    for t, rr in enumerate([good] * 6 + [bad] * 4):
        st = pf.state()
        fit = float(np.mean([rr[k] if k >= 0 else 0.0 for k in st["cls"]]))
        if w_slow == 0.0:
            w_slow = w_fast = fit
        w_slow += slow * (fit - w_slow)
        w_fast += fast * (fit - w_fast)
        p = max(0.0, 1.0 - w_fast / w_slow)
        n_before = pf.n_injected
        pf.update(rr)
        assert (pf.w_slow, pf.w_fast) == pytest.approx((w_slow, w_fast), rel=1e-12)
        k = pf.n_injected - n_before
        assert abs(k - p * pf.n) <= 5 * math.sqrt(pf.n * p * (1 - p)) + 1e-9, (t, k, p)
        injected.append(k)
    assert sum(injected[:6]) < sum(injected[6:]) and injected[-1] > 0.3 * pf.n
    assert (pf.state()["cls"] >= 0).all()     # injected particles lie in free space


def test_reset_uniform_forgets_and_bad_settings_are_refused(ws801, places):
    pf = RRPF(ws801, places, 1000, seed=5)
    for rr in views(places, 3, 2):
        pf.update(rr)
    pf.reset_uniform()
    assert (pf.state()["score"] == 0).all()
    for kw in ({"min_ess": 1.5}, {"min_ess": 0.5, "weight": "latest"},
               {"recovery_alpha": (0.5, 0.1)}):
        with pytest.raises(ValueError):
            RRPF(ws801, places, 100, **kw)


def test_an_injected_particle_keeps_the_score_of_the_one_it_replaces(ws801, places):
    pf = RRPF(ws801, places, 3000, seed=6, recovery_alpha=(0.01, 0.9))
    for rr in views(places, 3, 3):
        pf.update(rr)
    before, n_before = pf.state(), pf.n_injected
    pf._inject(0.1 * pf.w_slow)                # a view that fits far worse: injection
    after = pf.state()
    moved = (after["x"] != before["x"]) | (after["y"] != before["y"])
    assert 0.3 * pf.n < moved.sum() < pf.n and pf.n_injected - n_before == moved.sum()
    np.testing.assert_array_equal(after["score"], before["score"])
    # injected positions spread over the free space: every fifth of x is visited
    x0, _, x1, _ = ws801.extent
    assert len(np.unique(((after["x"][moved] - x0) / (x1 - x0) * 5).astype(int))) == 5
