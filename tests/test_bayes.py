"""The Bayesian particle filter (egoloc.bayes): kernels against NumPy, posterior against an
exact grid Bayes filter, the RRPF's observe, and paired episodes."""
import math
import zlib

import numpy as np
import pytest

from egoloc import workspace
from egoloc.bayes import BayesPF, resample_kernel, update_numpy, weigh_kernel
from egoloc.episode import Robot, TABLE1_ACTIONS
from egoloc.places import GridPlaces
from egoloc.rrpf import RRPF, reciprocal_ranks
from egoloc.workspace import SegmentationNoise
from egoloc.workspace.motion import MotionNoise


@pytest.fixture(scope="module")
def tiny():
    """A 3 x 3-cell apartment: 9 place cells x 12 heading bins = 108 classes."""
    ws = workspace.generate(7, 3, 3)
    return ws, GridPlaces(ws)


def free_area_prior(ws, places):
    """The class prior of a pose uniform over free space, written independently of the
    filter: free raster cell centres classified by the places, counted per place cell."""
    fy, fx = np.nonzero(ws.free_map)
    x = ws.raster_origin[0] + (fx + 0.5) * ws.raster_res
    y = ws.raster_origin[1] + (fy + 0.5) * ws.raster_res
    cell = places.classify(np.column_stack([x, y, np.zeros_like(x)])) // places.n_bins
    assert (cell >= 0).all()
    area = np.bincount(cell, minlength=places.n_cells) / len(cell)
    return area, np.repeat(area / places.n_bins, places.n_bins)


@pytest.mark.parametrize("resample_ess", [1.0, 0.0])
def test_kernels_equal_the_numpy_update(tiny, resample_ess):
    """Same particles (some dead, unequal log-weights), same scores, same offset: the kernels
    give the NumPy transcription's log-weights, per-class mass, ESS and resampled particles."""
    ws, places = tiny
    pf = BayesPF(ws, places, n_particles=3000, seed=1, collision="die")
    pf.predict((40.0, 1.5))                        # drives that hit something kill
    rng = np.random.default_rng(3)
    particles = pf._particles.copy()
    particles[4] = np.log(rng.uniform(0.1, 1.0, pf.n) / pf.n)
    cls = pf._cls.copy()
    assert 0 < (cls < 0).sum() < pf.n
    loglik = pf.log_likelihood(2.0 * rng.standard_normal(places.n_classes))
    u0 = 0.3718
    ref, ref_cls, ref_ess, resampled = update_numpy(particles, cls, loglik, resample_ess, u0)
    assert resampled == (resample_ess == 1.0)

    logw, mass, weights = particles[4].copy(), np.empty(places.n_classes), np.empty(pf.n)
    ess = weigh_kernel(logw, cls, loglik, mass, weights)
    weighed = particles.copy()
    weighed[4] = logw
    np.testing.assert_allclose(ess, ref_ess, rtol=1e-12)
    w = np.exp(logw)
    np.testing.assert_array_equal(weights, [math.exp(v) for v in logw])   # libm's exp
    np.testing.assert_allclose(mass, np.bincount(cls[cls >= 0], w[cls >= 0],
                                                 places.n_classes), rtol=0, atol=1e-12)
    assert abs(mass.sum() - 1.0) < 1e-12 and (logw[cls < 0] == -np.inf).all()
    if resampled:
        out, out_cls = np.empty_like(particles), np.empty_like(cls)
        resample_kernel(weighed, out, cls, out_cls, u0, weights)
        np.testing.assert_array_equal(out_cls, ref_cls)
        np.testing.assert_array_equal(out[:4], ref[:4])
        np.testing.assert_allclose(out[4], ref[4], rtol=0, atol=1e-12)
        assert (out_cls >= 0).all()                # dead particles are never copied
    else:
        np.testing.assert_array_equal(ref_cls, cls)
        np.testing.assert_array_equal(ref[:4], particles[:4])
        np.testing.assert_allclose(logw, ref[4], rtol=0, atol=1e-12)
    # the filter's own update runs these kernels on its pool's next offset
    pf._particles, pf._cls = particles.copy(), cls.copy()
    pf.resample_ess = resample_ess
    u0_pf = pf._pools["uniform"][pf._offsets["uniform"]]
    ref, ref_cls, _, _ = update_numpy(particles, cls, loglik, resample_ess, u0_pf)
    pf.update_loglik(loglik)
    np.testing.assert_array_equal(pf._cls, ref_cls)
    np.testing.assert_allclose(pf._particles, ref, rtol=0, atol=1e-12)
    post = pf.class_posterior()
    alive = ref_cls >= 0
    np.testing.assert_allclose(post, np.bincount(ref_cls[alive], np.exp(ref[4][alive]),
                                                 places.n_classes), rtol=0, atol=1e-12)


def within_monte_carlo(p, exact, n_eff):
    """max |p - exact| against 5 sd of a class share estimated from n_eff samples, plus 2e-3
    slack (the estimate after resampling carries earlier resampling noise too)."""
    bound = 5.0 * np.sqrt(exact * (1.0 - exact) / n_eff) + 2e-3
    return float((np.abs(p - exact) / bound).max())


def test_posterior_equals_the_exact_grid_bayes_filter(tiny):
    """Turns in place by multiples of the bin width, no motion noise: the exact filter is
    prior (free area of the cell / n_bins), times each view's likelihood, bins shifted by
    each turn. 100,000 particles match it within Monte Carlo error; the same bound rejects
    the exact filter with the likelihood on the neighbouring bin and the RRPF's normalised
    class scores."""
    ws, places = tiny
    nb, K = places.n_bins, places.n_classes
    _, prior = free_area_prior(ws, places)
    still = MotionNoise(0.0, 0.0, 0.0, 0.0)
    pf = BayesPF(ws, places, n_particles=100_000, seed=0, motion_noise=still)
    rr = RRPF(ws, places, n_particles=100_000, seed=0, motion_noise=still)
    assert within_monte_carlo(pf.class_posterior(), prior, pf.n) < 1.0
    rng = np.random.default_rng(0)
    exact, wrong, n_eff = prior.copy(), prior.copy(), pf.n
    turns = (30.0, -90.0, 180.0)
    for t in range(4):
        lik = np.exp(rng.standard_normal(K))       # any positive K-vector, as log scores
        pf.observe(np.log(lik))
        rr.observe(np.log(lik))
        exact = exact * lik / (exact @ lik)
        off = np.roll(lik.reshape(-1, nb), 1, axis=1).ravel()
        wrong = wrong * off / (wrong @ off)
        n_eff = min(n_eff, pf.last_ess)
        post = pf.class_posterior()
        assert abs(post.sum() - 1.0) < 1e-9
        assert within_monte_carlo(post, exact, n_eff) < 1.0, t
        assert within_monte_carlo(post, wrong, n_eff) > 3.0, t
        q = rr.class_scores()
        assert within_monte_carlo(q / q.sum(), exact, n_eff) > 3.0, t
        np.testing.assert_array_equal(pf.class_scores(), post)
        assert post[pf.top1()] == post.max()
        if t < 3:
            pf.predict((turns[t], 0.0))
            rr.predict((turns[t], 0.0))
            shift = int(turns[t] // 30)
            exact = np.roll(exact.reshape(-1, nb), shift, axis=1).ravel()
            wrong = np.roll(wrong.reshape(-1, nb), shift, axis=1).ravel()
            assert within_monte_carlo(pf.class_posterior(), exact, n_eff) < 1.0, t
    assert pf.n_resampled >= 1


def wrapped_gaussian_turn(density, turn_deg, sd_deg, step_deg):
    """The heading densities (cells, n) on a grid of ``step_deg`` turned by ``turn_deg``
    (a multiple of the step) plus Gaussian noise of ``sd_deg``: a circular convolution."""
    n = density.shape[1]
    offset = (np.arange(n) - n // 2) * step_deg
    kernel = sum(np.exp(-0.5 * ((offset + 360.0 * w) / sd_deg) ** 2) for w in (-1, 0, 1))
    kernel = np.roll(kernel / kernel.sum(), -(n // 2) + int(round(turn_deg / step_deg)))
    return np.real(np.fft.ifft(np.fft.fft(density, axis=1) * np.fft.fft(kernel)[None], axis=1))


def test_posterior_tracks_turn_noise_like_a_fine_heading_grid(tiny):
    """Turns in place with Gaussian turn noise: the exact filter tracks each cell's heading
    density on a 0.1 deg grid (uniform prior, the likelihood of the 30 deg bin each grid
    heading lies in, each turn a shift convolved with the noise's Gaussian); the particles'
    class posterior matches its bin sums, and not those of the noise-free filter."""
    ws, places = tiny
    nb, K = places.n_bins, places.n_classes
    area, _ = free_area_prior(ws, places)
    noise = MotionNoise(rot_abs_deg=6.0, rot_rel=0.07, fwd_abs_m=0.0, fwd_rel=0.0)
    pf = BayesPF(ws, places, n_particles=100_000, seed=2, motion_noise=noise)
    step = 0.1
    fine = int(round(360 / step))
    per_bin = fine // nb
    exact = np.repeat(area[:, None] / fine, fine, axis=1)      # (cells, fine headings)
    plain = exact.copy()                                       # the same, without noise
    rng = np.random.default_rng(1)
    n_eff = pf.n
    turns = (30.0, -90.0, 45.0)
    for t in range(4):
        lik = np.exp(rng.standard_normal(K))
        pf.observe(np.log(lik))
        for d in (exact, plain):
            d *= np.repeat(lik.reshape(-1, nb), per_bin, axis=1)
            d /= d.sum()
        n_eff = min(n_eff, pf.last_ess)
        post = pf.class_posterior()
        binned = exact.reshape(-1, nb, per_bin).sum(axis=2).ravel()
        assert within_monte_carlo(post, binned, n_eff) < 1.0, t
        if t >= 2:                                  # after noisy turns the two differ
            plain_binned = plain.reshape(-1, nb, per_bin).sum(axis=2).ravel()
            assert within_monte_carlo(post, plain_binned, n_eff) > 2.0, t
        if t < 3:
            pf.predict((turns[t], 0.0))
            sd = noise.sd(turns[t], 0.0)[0]
            exact = np.maximum(wrapped_gaussian_turn(exact, turns[t], sd, step), 0.0)
            plain = np.roll(plain, int(round(turns[t] / step)), axis=1)


def test_rrpf_observe_is_update_of_reciprocal_ranks(tiny):
    ws, places = tiny
    a = RRPF(ws, places, n_particles=2000, seed=4, collision="bump")
    b = RRPF(ws, places, n_particles=2000, seed=4, collision="bump")
    rng = np.random.default_rng(5)
    a.reset(np.random.default_rng(6))
    b.reset(np.random.default_rng(6))
    for t in range(5):
        scores = rng.standard_normal(places.n_classes)
        scores[:3] = scores[3]                      # ties too
        a.observe(scores)
        b.update(reciprocal_ranks(scores))
        for k, v in a.state().items():
            np.testing.assert_array_equal(v, b.state()[k])
        np.testing.assert_array_equal(a.class_scores(), b.class_scores())
        assert a.top1() == b.top1()
        action = TABLE1_ACTIONS[t]
        a.predict(action, bumped=bool(t % 2))
        b.predict(action, bumped=bool(t % 2))


class ViewHashClassifier:
    """Scores that depend on the perceived view (a hash of its scene graph's labels)."""

    def __init__(self, n_classes):
        self.n_classes = n_classes

    def scores(self, emap):
        h = zlib.crc32(np.ascontiguousarray(emap.x).tobytes()) % 997
        return 3.0 * np.sin(np.arange(self.n_classes) * (0.01 + h * 1e-3))


def count_restarts(pf):
    """A list whose one element counts the pool restarts of ``pf`` from now on."""
    count, draw = [0], pf._draw

    def counted(kind, size):
        count[0] += pf._offsets[kind] + size > pf._pools[kind].shape[0]
        return draw(kind, size)
    pf._draw = counted
    return count


@pytest.mark.parametrize("collision", ["stop", "die"])
def test_rrpf_and_bayes_episodes_pair(tiny, collision):
    """Two robots, one with the RRPF and one with the Bayes filter (same n and pools, a
    small pool so that pools restart from the episode's generator mid-episode), the same
    classifier, noise, start poses and episode generator: every viewpoint sees the same
    perceived view, under random (passive) actions and under a fixed action list, and the
    generator ends in the same state."""
    ws, places = tiny
    clf = ViewHashClassifier(places.n_classes)
    kw = dict(n_particles=300, seed=0, collision=collision, pool_size=64)
    robots = [Robot(ws, places, clf, f(ws, places, **kw), noise=SegmentationNoise())
              for f in (RRPF, BayesPF)]
    restarts = []
    for robot in robots:
        restarts.append(count_restarts(robot.pf))
    starts = ws.sample_free_poses(6, np.random.default_rng(8))
    runs = []
    for robot in robots:
        rng = np.random.default_rng(9)
        episodes = [robot.episode(p, "passive", rng, record=True) for p in starts]
        fixed = []
        for p in starts[:3]:
            robot.pf.reset(rng)
            pose = p
            for a in (1, 6, 0, 3):
                view = robot.sense(pose, rng)[0]
                fixed.append(view)
                pose, _ = robot.move(pose, a, rng)
        runs.append((episodes, fixed, rng.bit_generator.state))
    (ep_a, fixed_a, state_a), (ep_b, fixed_b, state_b) = runs
    for ea, eb in zip(ep_a, ep_b):
        for ca, cb in zip(ea.cycles, eb.cycles):
            np.testing.assert_array_equal(ca.view, cb.view)
            np.testing.assert_array_equal(ca.pose, cb.pose)
            assert ca.action == cb.action
    for va, vb in zip(fixed_a, fixed_b):
        np.testing.assert_array_equal(va, vb)
    assert state_a == state_b
    # the pools did restart from the episode generator, alike, and the filters differ
    assert restarts[0] == restarts[1] and restarts[0][0] > 0
    assert not np.array_equal(robots[0].pf.class_scores(), robots[1].pf.class_scores())


def test_bayes_interface(tiny):
    """Snapshot and restore replay an update exactly; update is observe; reset(rng) draws
    what the RRPF's draws; the pose estimate lies in the top-1 class."""
    ws, places = tiny
    pf = BayesPF(ws, places, n_particles=2000, seed=3, temperature=0.5)
    other = BayesPF(ws, places, n_particles=2000, seed=3, temperature=0.5)
    rr = RRPF(ws, places, n_particles=2000, seed=3)
    rngs = [np.random.default_rng(2) for _ in range(3)]
    for f, r in zip((pf, other, rr), rngs):
        f.reset(r)
    assert rngs[0].bit_generator.state == rngs[2].bit_generator.state
    np.testing.assert_array_equal(pf.poses(), rr.poses())
    scores = np.random.default_rng(4).standard_normal(places.n_classes)
    snap = pf.snapshot()
    pf.observe(scores)
    first = pf.state()
    pf.restore(snap)
    pf.observe(scores)
    other.update(scores)
    for k, v in first.items():
        np.testing.assert_array_equal(v, pf.state()[k])
        np.testing.assert_array_equal(v, other.state()[k])
    k = pf.top1()
    assert places.classify(np.array([pf.pose_estimate()]))[0] // places.n_bins \
        == k // places.n_bins
    assert pf.sample_poses(np.random.default_rng(0), 5).shape == (5, 3)
    with pytest.raises(ValueError):
        BayesPF(ws, places, n_particles=10, temperature=0.0)
    with pytest.raises(ValueError):
        pf.observe(np.full(places.n_classes, np.nan))
