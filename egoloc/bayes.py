"""Bayesian particle filter over grid place classes: the textbook filter beside the paper's RRPF.

``BayesPF`` shares the RRPF's world, motion model and randomness (``rrpf.ParticleFilterBase``:
the free raster, ``predict_kernel``'s drives and collisions, the pre-drawn pools, ``reset``,
``snapshot`` / ``restore``) and differs only in what a view does to the particles:

- each particle carries a log-weight (row 4 of the particle array, float64, normalised so
  that the weights exp(log-weight) sum to 1);
- a view's measurement is the classifier's class probability p = softmax(scores / T): every
  classifier's scores are read as logits (the GCN's and the logistic histogram's are logits;
  the 1-NN histogram's cosines become exp(cos / T) weights; log-probabilities are exact at
  T = 1, since softmax(log p) = p). The log-weight of a particle of class k grows by log p[k],
  and a particle outside every class (class -1) gets -inf. With ``class_prior`` the
  measurement is the scaled likelihood p[k] / prior[k] instead (the classifier's posterior
  divided by the class prior of its training views, "free" for the free-area prior of views
  drawn uniformly over free space);
- systematic resampling, offset by one uniform of the filter's pool, only when the
  effective sample size 1 / sum w^2 falls below ``resample_ess`` x n; the copies get uniform
  log-weights -log n;
- estimates by particle mass: ``class_posterior`` (K,) is the weight of each class's
  particles (over the live ones), ``class_scores`` (the planner's state) returns it,
  ``top1`` is its argmax (ties: the class at a uniform drawn at each update along the tied
  ones, as the RRPF breaks ties, never by class id), ``pose_estimate`` the weighted mean
  position and circular mean heading of the top-1 class's particles.

Randomness per update is the RRPF's (one uniform for the resampling offset, drawn whether or
not it resamples, one for ties; a reinitialisation after every particle died draws 4 n more),
and ``reset(rng)`` draws what the RRPF's draws, so two filters of equal ``n_particles`` and
``pool_size`` run on one episode generator leave it in the same state: paired episodes see
the same views. ``update_numpy`` is the plain NumPy transcription of one update that the
kernels must equal. Design note: docs/design/rrpf.md, "The Bayesian particle filter".
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from egoloc.rrpf import ParticleFilterBase


@njit(cache=True, error_model="numpy")
def weigh_kernel(logw, cls, loglik, mass, w):
    """The measurement update in place: logw[i] += loglik[cls[i]] (-inf where cls[i] < 0),
    then normalised in log space (sum exp(logw) = 1); w[i] = exp(logw[i]) (what
    ``resample_kernel`` resamples by); mass[k] = the weight of class k's particles. Returns
    the effective sample size 1 / sum w^2, or 0 when every weight vanished (logw then all
    -inf, mass 0, w not written)."""
    n = logw.shape[0]
    top = -np.inf
    for i in range(n):
        k = cls[i]
        v = logw[i] + loglik[k] if k >= 0 else -np.inf
        logw[i] = v
        top = max(top, v)
    mass[:] = 0.0
    if top == -np.inf:
        return 0.0
    total = 0.0
    for i in range(n):
        total += math.exp(logw[i] - top)
    shift = top + math.log(total)
    sq = 0.0
    for i in range(n):
        v = logw[i] - shift
        logw[i] = v
        wi = math.exp(v)
        w[i] = wi
        sq += wi * wi
        k = cls[i]
        if k >= 0:
            mass[k] += wi
    return 1.0 / sq


@njit(cache=True, error_model="numpy")
def resample_kernel(particles, spare, cls, cls_out, u0, weights):
    """Systematic resampling by the weights ``weights`` = exp(particles[4]) (as
    ``weigh_kernel`` leaves them): copy j (into ``spare``, ``cls_out``) is particle min(last,
    first i with cum[i] > (u0 + j) total / n), cum the running sum of the weights, total its
    last value, ``last`` the last particle of positive weight; every copy gets log-weight
    -log n."""
    n = particles.shape[1]
    cum = np.empty(n)
    total, last = 0.0, -1
    for i in range(n):
        w = weights[i]
        total += w
        cum[i] = total
        if w > 0.0:
            last = i
    step = total / n
    uniform = -math.log(n)
    i = 0
    for j in range(n):
        pos = (u0 + j) * step
        while i < last and cum[i] <= pos:
            i += 1
        for r in range(4):
            spare[r, j] = particles[r, i]
        spare[4, j] = uniform
        cls_out[j] = cls[i]


@njit(cache=True, error_model="numpy")
def mass_kernel(logw, cls, mass):
    """mass[k] = the weight of class k's particles over that of all particles of a class
    (cls >= 0); 0 everywhere when none has weight."""
    top = -np.inf
    for i in range(logw.shape[0]):
        if cls[i] >= 0:
            top = max(top, logw[i])
    mass[:] = 0.0
    if top == -np.inf:
        return
    total = 0.0
    for i in range(logw.shape[0]):
        k = cls[i]
        if k >= 0:
            w = math.exp(logw[i] - top)
            mass[k] += w
            total += w
    for k in range(mass.shape[0]):
        mass[k] /= total


def log_likelihood(scores, temperature=1.0, log_prior=None):
    """(K,) float64 log p = log softmax(scores / T) (minus ``log_prior`` when given): the
    measurement a view's classifier ``scores`` make, every classifier's scores read as
    logits."""
    z = np.asarray(scores, np.float64) / temperature
    z = z - z.max()
    out = z - math.log(float(np.exp(z).sum()))
    return out if log_prior is None else out - log_prior


def update_numpy(particles, cls, loglik, resample_ess, u0):
    """One ``BayesPF`` update in plain NumPy (the peer of ``weigh_kernel`` and
    ``resample_kernel``): the weighed particles (5, n) and their classes, resampled
    systematically with offset ``u0`` when the effective sample size is below
    ``resample_ess`` x n; returns (particles, cls, ESS before resampling, resampled?). ESS 0:
    every weight vanished, nothing resampled."""
    particles, cls = particles.copy(), cls.copy()
    n = particles.shape[1]
    v = np.where(cls >= 0, particles[4] + loglik[np.maximum(cls, 0)], -np.inf)
    top = v.max()
    if top == -np.inf:
        particles[4] = v
        return particles, cls, 0.0, False
    v = v - (top + math.log(float(np.sum(np.exp(v - top)))))
    particles[4] = v
    w = np.exp(v)
    ess = 1.0 / float(np.sum(w * w))
    if not ess < resample_ess * n:
        return particles, cls, ess, False
    cum = np.cumsum(np.exp(particles[4]))
    total = cum[-1]
    last = int(np.flatnonzero(np.exp(particles[4]) > 0)[-1])
    idx = np.minimum(np.searchsorted(cum, (u0 + np.arange(n)) * (total / n), side="right"),
                     last)
    out = particles[:, idx]
    out[4] = -math.log(n)
    return out, cls[idx], ess, True


class BayesPF(ParticleFilterBase):
    """Bayesian particle filter over grid place classes (module docstring).

    ws, places, n_particles, seed, motion_noise, collision, pool_size: as the RRPF's (the
    same motion model, world and pools: ``rrpf.ParticleFilterBase``).
    temperature: T of the measurement softmax(scores / T) (> 0); to be fit on held-out
    validation views (Table 1's: ``egoloc.experiments.table1_temperature``).
    resample_ess: resample when the effective sample size falls below this fraction of n
    (0: never, 1: at every view whose weights are not all equal).
    class_prior: None (the measurement is the classifier's probability), "free" (divide it
    by the free-area class prior ``free_area_prior``) or a (K,) positive array to divide by.
    """

    def __init__(self, ws, places, n_particles=10_000, seed=0, motion_noise=None,
                 collision="stop", temperature=1.0, resample_ess=0.5, class_prior=None,
                 pool_size=1 << 21):
        if not (temperature > 0 and math.isfinite(temperature)):
            raise ValueError(f"temperature must be a finite number > 0, got {temperature}")
        if not 0.0 <= resample_ess <= 1.0:
            raise ValueError(f"resample_ess is a fraction of the particles in 0..1, got "
                             f"{resample_ess}")
        super().__init__(ws, places, n_particles, seed, motion_noise, collision, pool_size)
        self.temperature, self.resample_ess = float(temperature), float(resample_ess)
        if class_prior is None:
            self._log_prior = None
        else:
            prior = (self.free_area_prior() if isinstance(class_prior, str) and
                     class_prior == "free" else np.asarray(class_prior, np.float64))
            if prior.shape != (self.n_classes,) or not (prior > 0).all():
                raise ValueError(f"class_prior must be 'free' or ({self.n_classes},) positive "
                                 "numbers")
            self._log_prior = np.log(prior / prior.sum())
        self.class_prior = class_prior
        self._mass = np.empty(self.n_classes)
        self._w = np.empty(self.n)             # the weights of the last weighing
        self._mass_fresh = False
        self.n_resampled = 0
        self.last_ess = float(self.n)          # ESS of the last update, before resampling
        self.reset()

    # -- ParticleFilterBase hooks -----------------------------------------------------------
    def _clear_weights(self):
        self._particles[4] = -math.log(self.n)

    def _moved(self):
        self._mass_fresh = False

    def _weights(self):
        """The particle weights (0 outside every class)."""
        return np.where(self._cls >= 0, np.exp(self._particles[4]), 0.0)

    def _pose_weights(self, mine):
        """The weights of the particles (uniform when they all vanish)."""
        w = np.exp(self._particles[4, mine])
        return w if w.sum() > 0 else np.ones_like(w)

    # -- the measurement ----------------------------------------------------------------------
    def free_area_prior(self):
        """(K,) the class prior of a pose uniform over free space: the free raster area of the
        class's place cell over all free area, / n_bins."""
        table = self.geometry.table[:-1]
        cells = np.bincount(table[table >= 0] // self.places.n_bins,
                            minlength=self.places.n_cells).astype(np.float64)
        return np.repeat(cells / cells.sum() / self.places.n_bins, self.places.n_bins)

    def log_likelihood(self, scores):
        """(K,) the log measurement of a view's classifier ``scores`` (``log_likelihood``
        with this filter's temperature and class prior)."""
        scores = np.asarray(scores, np.float64)
        if scores.shape != (self.n_classes,) or not np.isfinite(scores).all():
            raise ValueError(f"scores must be ({self.n_classes},) finite numbers, got "
                             f"shape {scores.shape}")
        return log_likelihood(scores, self.temperature, self._log_prior)

    def observe(self, scores):
        """Fuse a view given by the classifier's ``scores`` (K,) (what ``Robot.sense``
        calls): ``update_loglik(log_likelihood(scores))``."""
        self.update_loglik(self.log_likelihood(scores))

    def update(self, scores):
        """``observe``: for this filter the observation of a view is a score vector read as
        logits (reciprocal ranks passed here, as to the RRPF's ``update``, are read so too:
        a weak but valid measurement softmax(rr / T))."""
        self.observe(scores)

    def update_loglik(self, loglik):
        """Multiply the weights by exp(``loglik``[class]) (K,), normalise, and resample when
        the effective sample size is below resample_ess x n. If no particle keeps any
        weight (all outside every class, only with collision 'die' or 'bump') the filter
        re-initialises uniformly (``n_reinit``) and weighs the same view again."""
        loglik = np.ascontiguousarray(loglik, dtype=np.float64)
        if loglik.shape != (self.n_classes,) or np.isnan(loglik).any() or (
                loglik == np.inf).any():
            raise ValueError(f"loglik must be ({self.n_classes},) numbers < inf")
        if not self._update_once(loglik):
            self.n_reinit += 1
            self.reset()
            self._update_once(loglik)
        self._tie_u = float(self._draw("uniform", 1)[0])

    def _update_once(self, loglik):
        """One weighing + (maybe) resampling; False when every weight vanished."""
        u0 = float(self._draw("uniform", 1)[0])
        ess = weigh_kernel(self._particles[4], self._cls, loglik, self._mass, self._w)
        if ess == 0.0:
            self._mass_fresh = False
            return False
        self.last_ess = ess
        self._mass_fresh = True
        if ess < self.resample_ess * self.n:
            resample_kernel(self._particles, self._spare, self._cls, self._cls_q, u0, self._w)
            self._particles, self._spare = self._spare, self._particles
            self._cls, self._cls_q = self._cls_q, self._cls
            self.n_resampled += 1
            self._mass_fresh = False
        return True

    # -- estimates ----------------------------------------------------------------------------
    def _posterior(self):
        if not self._mass_fresh:
            mass_kernel(self._particles[4], self._cls, self._mass)
            self._mass_fresh = True
        return self._mass

    def class_posterior(self):
        """(K,) float64: the weight of each class's particles, over that of all particles of
        a class (sums to 1; all 0 when no particle has weight)."""
        return self._posterior().copy()

    def class_scores(self):
        """The class posterior: the planner's state."""
        return self.class_posterior()

    def top1(self):
        """The class of highest posterior mass; a tie goes to the class at this update's
        drawn uniform along the tied classes (never by class id)."""
        post = self._posterior()
        tied = np.flatnonzero(post == post.max())
        return int(tied[min(int(self._tie_u * len(tied)), len(tied) - 1)])

    def pose_estimate(self, top1=None):
        """(x m, y m, theta rad in [0, 2 pi)): the weight-weighted mean position and circular
        mean heading of the particles of the top-1 class; ``top1``: that class when the
        caller has it already."""
        return super().pose_estimate(top1)

    def reset_uniform(self):
        """A global relocalisation request: particles and weights uniform again."""
        self.reset()

    def state(self):
        """Copies of the particle arrays: x, y, c, s, logw (float64) and cls (int32)."""
        return dict(zip(("x", "y", "c", "s", "logw"), self._particles.copy()),
                    cls=self._cls.copy())
