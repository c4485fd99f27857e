"""Reciprocal-rank particle filter (RRPF, paper section 3.2, Algorithm 1).

Particles are a struct of arrays ``P`` (5, n) float64: x, y (m), heading as a unit vector
(c, s), and the fused score; ``cls`` (n,) int32 is each particle's place class (-1: occupied
or off the map). The hot loops are module-level Numba kernels that take every random number
as a pre-drawn array, so a plain transcription fed the same numbers must agree with them;
``RRPF`` is the thin stateful class above them and ``NumpyRRPF`` the same filter in plain
vectorised NumPy (the peer for benchmarks). ``ablation`` and ``benchmark_update`` measure the
design decisions and the speed.
"""
from __future__ import annotations

import math
import time

import numpy as np
from numba import njit

from egoloc.workspace.motion import STOP_GAP_M, MotionNoise, free_run

WEIGHTS = ("score", "square", "exp", "latest")   # resampling weight = f(particle score)


@njit(cache=True, error_model="numpy")
def heading_bin(c, s, cb):
    """floor((theta mod 2 pi) / bin) of the unit heading (c, s) without atan2 or branches, for
    an even number of bins: a heading in the lower half-plane is turned by pi (exact negation),
    then its cosine, decreasing on [0, pi], is compared with ``cb`` = cos(k * bin), k = 1 ..
    n_bins / 2 - 1 (a tuple)."""
    lower = (s < 0.0) | ((s == 0.0) & (c < 0.0))
    c = c * (1.0 - 2.0 * lower)
    b = (len(cb) + 1) * lower
    for k in range(len(cb)):
        b += c <= cb[k]
    return b


@njit(cache=True, error_model="numpy")
def raster_cell(x, y, grid):
    """Flat index of the free-raster cell holding (x, y), or nx * ny (the table's sentinel)
    off the raster; grid = (x0 m, y0 m, 1 / resolution 1/m, nx, ny)."""
    x0, y0, inv_res, nx, ny = grid
    fx = (x - x0) * inv_res
    fy = (y - y0) * inv_res
    inside = (fx >= 0.0) & (fx < nx) & (fy >= 0.0) & (fy < ny)
    j = min(max(int(fy), 0), ny - 1) * nx + min(max(int(fx), 0), nx - 1)
    return j if inside else nx * ny


@njit(cache=True, error_model="numpy")
def classify_kernel(P, cls, table, grid, cb):
    """cls[i] = class of particle i: table[raster cell] + heading bin, -1 where the table
    says occupied. ``table`` (nx * ny + 1,) int32 holds place index * n_bins on free raster
    cells (raster order) and -1 on occupied ones and on the sentinel.
    (Helpers take no arrays: passing one costs atomic reference counting per call.)"""
    for i in range(cls.shape[0]):
        k = table[raster_cell(P[0, i], P[1, i], grid)]
        cls[i] = k + heading_bin(P[2, i], P[3, i], cb) if k >= 0 else -1


@njit(cache=True, error_model="numpy")
def turn(c, s, ca, sa, delta):
    """Unit vector (c, s) rotated by the angle with cosine/sine (ca, sa) and then by the small
    angle ``delta`` rad, whose cos/sin come from their Taylor series to delta^8 / delta^9
    (angle error < 1e-9 for |delta| < 0.55 rad); renormalised by one Newton step."""
    d2 = delta * delta
    cd = 1.0 - d2 * 0.5 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0)
                                                       * (1.0 - d2 * (1.0 / 56.0))))
    sd = delta * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * 0.05 * (1.0 - d2 * (1.0 / 42.0)
                                                                * (1.0 - d2 * (1.0 / 72.0)))))
    ct = ca * cd - sa * sd
    st = sa * cd + ca * sd
    nc = c * ct - s * st
    ns = s * ct + c * st
    g = 1.5 - 0.5 * (nc * nc + ns * ns)
    return nc * g, ns * g


COLLISIONS = ("stop", "die", "bump")   # what an obstacle on a particle's drive does


@njit(cache=True, error_model="numpy")
def predict_kernel(P, cls, ca, sa, rot_sd, fwd, fwd_sd, z, collision, bumped, table, grid, cb,
                   clear):
    """Motion model (Algorithm 1, steps 5-8) in place: particle i turns by the commanded
    rotation (cos/sin ``ca``, ``sa``) plus ``rot_sd * z[i]`` rad, then drives
    max(0, ``fwd + fwd_sd * z[n + i]``) m along its new heading by ``motion.free_run``, the
    robot's own drive, which stops before the first occupied raster cell; then its class is
    refreshed (step 10). ``collision`` (index into COLLISIONS): 0 the stopped particle lives on
    where it stopped; 1 it dies (class -1); 2 it lives, but when the robot's bump sensor
    reported (``bumped`` 0 or 1; -1: no report) every particle whose own drive disagrees with
    the report dies."""
    x, y, c, s = P[0], P[1], P[2], P[3]
    x0, y0, inv_res, nx, ny = grid
    n = x.shape[0]
    for i in range(n):
        ci, si = turn(c[i], s[i], ca, sa, rot_sd * z[i])
        f = max(0.0, fwd + fwd_sd * z[n + i])
        done = free_run(x[i], y[i], ci, si, f, clear, nx, ny, x0, y0, inv_res) if f > 0.0 \
            else 0.0
        xi, yi = x[i] + done * ci, y[i] + done * si
        x[i], y[i], c[i], s[i] = xi, yi, ci, si
        hit = done < f
        k = table[raster_cell(xi, yi, grid)]
        dead = (collision == 1 and hit) or (collision == 2 and bumped >= 0
                                            and hit != (bumped == 1))
        cls[i] = k + heading_bin(ci, si, cb) if k >= 0 and not dead else -1


@njit(cache=True, error_model="numpy")
def particle_weight(score, rr_k, alive, weight, tau, top):
    """Resampling weight of one particle by ``weight`` (index into WEIGHTS, 4: uniform):
    score, score^2, exp((score - top) / tau), rr of this view, 1; 0 when not alive."""
    if weight == 0:
        w = score
    elif weight == 1:
        w = score * score
    elif weight == 2:
        w = math.exp((score - top) / tau)
    elif weight == 3:
        w = rr_k
    else:
        w = 1.0
    return w if alive else 0.0


@njit(cache=True, error_model="numpy")
def total_weight(score, cls, rr, weight, tau, top):
    """(sum of the particle weights, index of the last particle of positive weight)."""
    total, last = 0.0, -1
    for i in range(score.shape[0]):
        k = cls[i]
        w = particle_weight(score[i], rr[max(k, 0)], k >= 0, weight, tau, top)
        total += w
        last = i if w > 0.0 else last
    return total, last


@njit(cache=True, error_model="numpy")
def update_kernel(P, Q, cls, cls_out, rr, weight, tau, carry, u0, pooled):
    """Observation, reciprocal-rank fusion and resampling (steps 9-17).

    score += rr[cls] (or = rr[cls] when not ``carry``; nothing for cls -1); weights by
    ``particle_weight``, 0 for occupied particles, uniform over the free ones when all
    weights vanish; systematic resampling with offset ``u0`` in [0, 1) copies rows of
    ``P``/``cls`` into ``Q``/``cls_out`` (a copy keeps its parent's score) and max-pools the
    copies' scores per class into ``pooled``. The cumulative weights are re-summed during the
    walk, in the same order, instead of stored. Returns the total weight; 0 means every
    particle was occupied and nothing was written."""
    score = P[4]
    n = score.shape[0]
    top = total = 0.0
    last = -1
    for i in range(n):
        k = cls[i]
        inc = rr[max(k, 0)] if k >= 0 else 0.0
        sc = score[i] + inc if carry else inc
        score[i] = sc
        top = max(top, sc if k >= 0 else 0.0)
        w = particle_weight(sc, inc, k >= 0, weight if weight != 2 else 0, tau, top)
        total += w
        last = i if w > 0.0 else last
    mode = weight
    if weight == 2:                    # exp((score - top) / tau) needs the top score first
        total, last = total_weight(score, cls, rr, mode, tau, top)
    if total <= 0.0:
        mode = 4
        total, last = total_weight(score, cls, rr, mode, tau, top)
        if total <= 0.0:
            return 0.0
    pooled[:] = 0.0
    step = total / n
    i = 0
    acc = particle_weight(score[0], rr[max(cls[0], 0)], cls[0] >= 0, mode, tau, top)
    for j in range(n):
        u = (u0 + j) * step
        while i < last and acc <= u:
            i += 1
            k = cls[i]
            acc += particle_weight(score[i], rr[max(k, 0)], k >= 0, mode, tau, top)
        for r in range(5):
            Q[r, j] = P[r, i]
        k = cls[i]
        cls_out[j] = k
        pooled[k] = max(pooled[k], score[i])
    return total


@njit(cache=True, error_model="numpy")
def pool_kernel(cls, score, out):
    """out[k] = max score of the particles of class k; 0 where class k has none."""
    out[:] = 0.0
    for i in range(cls.shape[0]):
        k = cls[i]
        if k >= 0 and score[i] > out[k]:
            out[k] = score[i]


class RRPF:
    """Reciprocal-rank particle filter over grid place classes.

    ws: Workspace; its raster ``free_map`` is the filter's occupancy, the same the robot moves
    in, and ``motion.free_run`` its drive, so particles stop at the obstacles the robot meets.
    places: GridPlaces with an even number of heading bins whose cells are aligned with that
    raster (cell_m a multiple of raster_res, same origin).
    motion_noise: the filter's own MotionNoise for each commanded action; None: the workspace's
    actuation noise model (the filter assumes what the robot can do).
    collision: one of COLLISIONS, see ``predict_kernel``.
    Scores carry through resampling (a copy keeps its parent's fused score), resampling
    weights are f(score) by ``weight`` (one of WEIGHTS), particles in occupied space get weight
    0, and if every particle is occupied the filter re-initialises uniformly (``n_reinit``
    counts it) and fuses the same view into the fresh particles; ``docs/design/rrpf.md``
    gives the measurements behind these choices.

    Randomness: a pool of float32 standard normals and one of float64 uniforms, drawn once from
    ``seed``; every call takes the next slice (a pool that runs out restarts at an offset drawn
    from the same generator, or from the episode's generator after ``reset(rng)``), so the same
    seed and calls give identical particles, and an episode started by ``reset(rng)`` replays
    alike whatever the filter ran before it.
    """

    def __init__(self, ws, places, n_particles=10_000, seed=0, motion_noise=None,
                 collision="stop", weight="score", tau=1.0, carry=True, pool_size=1 << 21):
        if n_particles < 1:
            raise ValueError(f"n_particles must be >= 1, got {n_particles}")
        if weight not in WEIGHTS:
            raise ValueError(f"weight must be one of {WEIGHTS}, got {weight!r}")
        if collision not in COLLISIONS:
            raise ValueError(f"collision must be one of {COLLISIONS}, got {collision!r}")
        if not tau > 0:
            raise ValueError(f"tau must be > 0, got {tau}")
        per = places.cell_m / ws.raster_res
        if abs(per - round(per)) > 1e-9 or not np.allclose(places.origin, ws.raster_origin):
            raise ValueError("place cells must be aligned with the workspace's free raster")
        if places.n_bins % 2 or places.n_bins > 1024:
            raise ValueError(f"needs an even number of bins <= 1024, got {places.n_bins}")
        self.ws, self.places, self.n = ws, places, int(n_particles)
        self.n_classes = places.n_classes
        self.motion_noise = ws.motion_noise if motion_noise is None else motion_noise
        self.collision, self.weight, self.tau, self.carry = collision, weight, tau, carry
        iy, ix = np.indices(ws.free_map.shape)
        cells = places.cell_table[iy // int(round(per)), ix // int(round(per))]
        table = np.where(ws.free_map, cells * places.n_bins, -1).astype(np.int32)
        if (table[ws.free_map] < 0).any():
            raise ValueError("a free raster cell lies outside every place")
        if (table.size + 1) * 1024 >= 2 ** 31:
            raise ValueError("free raster too large for int32 packed cells")
        a = np.arange(1, places.n_bins // 2) * places.bin_rad
        # (table + sentinel, grid, cb, clearance): the map arguments of the kernels
        self.geometry = (np.append(table.ravel(), np.int32(-1)), ws.raster_grid,
                         tuple(np.cos(a)), ws.clearance)
        self._free_iy, self._free_ix = np.nonzero(ws.free_map)
        self.rng = np.random.default_rng(seed)
        self._pools = {"normal": self.rng.standard_normal(max(pool_size, 8 * self.n),
                                                          dtype=np.float32),
                       "uniform": self.rng.random(max(pool_size >> 4, 8 * self.n))}
        self._offsets = {"normal": 0, "uniform": 0}
        self._restart_rng = self.rng           # where a pool that runs out restarts
        self._P, self._Q = np.empty((5, self.n)), np.empty((5, self.n))
        self._cls, self._cls_q = np.empty(self.n, np.int32), np.empty(self.n, np.int32)
        self._pooled = np.empty(self.n_classes)
        self._pooled_fresh = False             # _pooled holds class_scores of the particles
        self._tie_u = 0.5                      # uniform that breaks top-1 ties, per update
        self.n_reinit = 0
        self.reset()

    def _draw(self, kind, size):
        """The next ``size`` pre-drawn numbers of pool ``kind`` (a view)."""
        pool, off = self._pools[kind], self._offsets[kind]
        if off + size > pool.shape[0]:
            off = int(self._restart_rng.integers(0, pool.shape[0] - size + 1))
        self._offsets[kind] = off + size
        return pool[off:off + size]

    def reset(self, rng=None):
        """Particles uniform over the free raster (a free cell uniformly, then a uniform
        position inside it), uniform heading, every score 0. With ``rng`` (an episode's
        generator) the particles and the pool offsets of the episode's motion noise and
        resampling come from it, so an episode replays alike whatever ran before it."""
        if rng is not None:
            u = rng.random((4, self.n))
            for kind, pool in self._pools.items():
                self._offsets[kind] = int(rng.integers(0, pool.shape[0]))
            self._restart_rng = rng
        else:
            u = self._draw("uniform", 4 * self.n).reshape(4, self.n)
        k = np.minimum((u[0] * len(self._free_ix)).astype(np.int64), len(self._free_ix) - 1)
        res, (x0, y0) = self.ws.raster_res, self.ws.raster_origin
        a = 2.0 * np.pi * u[3]
        self._P[0] = x0 + (self._free_ix[k] + u[1]) * res
        self._P[1] = y0 + (self._free_iy[k] + u[2]) * res
        self._P[2], self._P[3], self._P[4] = np.cos(a), np.sin(a), 0.0
        classify_kernel(self._P, self._cls, *self.geometry[:3])
        self._pooled_fresh = False
        self._tie_u = 0.5

    def predict(self, action, bumped=None):
        """Move the particles by the commanded ``action`` (r deg counter-clockwise, then f m
        forward), the same pair the robot's ``ws.step`` executes, with the filter's own motion
        noise; never by the executed motion, which the robot cannot measure. ``bumped``: the
        robot's bump report for this drive (True / False), used when collision is 'bump'."""
        r_deg, f_m = float(action[0]), float(action[1])
        if not (math.isfinite(r_deg) and math.isfinite(f_m) and f_m >= 0):
            raise ValueError(f"action must be finite (r deg, f m >= 0), got {action}")
        rot_sd, fwd_sd = self.motion_noise.sd(r_deg, f_m)
        rot = math.radians(r_deg)
        predict_kernel(self._P, self._cls, math.cos(rot), math.sin(rot), math.radians(rot_sd),
                       f_m, fwd_sd, self._draw("normal", 2 * self.n),
                       COLLISIONS.index(self.collision), -1 if bumped is None else int(bumped),
                       *self.geometry)
        self._pooled_fresh = False

    def update(self, rr):
        """Fuse the reciprocal-rank vector ``rr`` (K,) of the current view, then resample."""
        rr = np.ascontiguousarray(rr, dtype=np.float64)
        if rr.shape != (self.n_classes,):
            raise ValueError(f"rr must have shape ({self.n_classes},), got {rr.shape}")
        if self._update_once(rr) == 0.0:
            self.n_reinit += 1
            self.reset()
            self._update_once(rr)
        self._tie_u = float(self._draw("uniform", 1)[0])

    def _update_once(self, rr):
        """One fusion + resampling; returns the total weight (0: nothing done)."""
        total = update_kernel(self._P, self._Q, self._cls, self._cls_q, rr,
                              WEIGHTS.index(self.weight), self.tau, self.carry,
                              self._draw("uniform", 1)[0], self._pooled)
        if total > 0.0:
            self._P, self._Q = self._Q, self._P
            self._cls, self._cls_q = self._cls_q, self._cls
            self._pooled_fresh = True
        return total

    def class_scores(self):
        """(K,) float64: max particle score per class, 0 for a class without particles."""
        if not self._pooled_fresh:             # after reset or predict; update pools itself
            pool_kernel(self._cls, self._P[4], self._pooled)
            self._pooled_fresh = True
        return self._pooled.copy()

    def top1(self):
        """The class of highest pooled score; ties go to the class holding the most particles,
        and any tie left to one drawn uniformly at this update (never by class id)."""
        pooled = self.class_scores()
        best = np.flatnonzero(pooled == pooled.max())
        if len(best) > 1:
            mass = np.bincount(self._cls[self._cls >= 0], minlength=self.n_classes)[best]
            best = best[mass == mass.max()]
        return int(best[min(int(self._tie_u * len(best)), len(best) - 1)])

    def poses(self):
        """(n, 3) particle poses (x, y, theta in [0, 2 pi)), for drawing."""
        P = self._P
        return np.column_stack([P[0], P[1], np.mod(np.arctan2(P[3], P[2]), 2 * np.pi)])

    def state(self):
        """Copies of the particle arrays: x, y, c, s, score (float64) and cls (int32)."""
        return dict(zip(("x", "y", "c", "s", "score"), self._P.copy()), cls=self._cls.copy())


def free_run_numpy(x, y, c, s, distance, clear, grid):
    """``motion.free_run`` for arrays of drives, vectorised: every drive takes a clearance jump
    or one cell boundary per round, until all have stopped."""
    x0, y0, inv_res, nx, ny = grid
    res = 1.0 / inv_res
    ix = np.floor((x - x0) * inv_res).astype(np.int64)
    iy = np.floor((y - y0) * inv_res).astype(np.int64)
    inside = (ix >= 0) & (iy >= 0) & (ix < nx) & (iy < ny)
    ok = inside & (distance > 0)
    ok[ok] = clear[iy[ok] * nx + ix[ok]] >= 0
    done = np.where(ok, np.nan, 0.0)
    t = np.zeros(len(x))
    sx, sy = np.where(c > 0, 1, -1), np.where(s > 0, 1, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        while ok.any():
            a = np.flatnonzero(ok)
            k = clear[iy[a] * nx + ix[a]]
            j = a[k > 0]                              # clear around: jump
            t[j] = np.minimum(distance[j], t[j] + k[k > 0] * res * (1.0 - 1e-9))
            end = t[j] >= distance[j]
            done[j[end]], ok[j[end]] = distance[j[end]], False
            j = j[~end]
            ix[j] = np.floor((x[j] + t[j] * c[j] - x0) * inv_res)
            iy[j] = np.floor((y[j] + t[j] * s[j] - y0) * inv_res)
            b = a[k == 0]                             # next to an occupied cell: one boundary
            tx = np.where(c[b] != 0, (x0 + (ix[b] + (sx[b] > 0)) * res - x[b]) / c[b], np.inf)
            ty = np.where(s[b] != 0, (y0 + (iy[b] + (sy[b] > 0)) * res - y[b]) / s[b], np.inf)
            t_next = np.minimum(tx, ty)
            end = t_next > distance[b]
            done[b[end]], ok[b[end]] = distance[b[end]], False
            b, tx, ty, t_next = b[~end], tx[~end], ty[~end], t_next[~end]
            jx = np.where(tx <= ty, ix[b] + sx[b], ix[b])
            jy = np.where(ty <= tx, iy[b] + sy[b], iy[b])
            inside = (jx >= 0) & (jy >= 0) & (jx < nx) & (jy < ny)
            blocked = ~inside
            blocked[inside] = clear[jy[inside] * nx + jx[inside]] < 0
            corner = (tx == ty) & ~blocked
            blocked[corner] = ((clear[iy[b[corner]] * nx + jx[corner]] < 0)
                               | (clear[jy[corner] * nx + ix[b[corner]]] < 0))
            stop = b[blocked]
            done[stop], ok[stop] = np.maximum(0.0, t_next[blocked] - STOP_GAP_M), False
            go = ~blocked
            ix[b[go]], iy[b[go]] = jx[go], jy[go]
            t[b[go]] = np.maximum(t[b[go]], t_next[go])
    return done


class NumpyRRPF(RRPF):
    """The same filter in plain vectorised NumPy: heading kept as an angle (np.cos/np.sin),
    np.searchsorted systematic resampling, np.maximum.at pooling. Same pools, same numbers:
    the peer for benchmarks and a cross-check of the kernels."""

    def reset(self, rng=None):
        super().reset(rng)
        self._theta = np.arctan2(self._P[3], self._P[2])

    def _lookup(self, x, y, theta):
        table, (x0, y0, inv_res, nx, ny) = self.geometry[:2]
        fx, fy = (x - x0) * inv_res, (y - y0) * inv_res
        inside = (fx >= 0) & (fx < nx) & (fy >= 0) & (fy < ny)
        k = np.full(len(x), -1, np.int32)
        k[inside] = table[fy[inside].astype(np.int64) * nx + fx[inside].astype(np.int64)]
        b = np.minimum((np.mod(theta, 2 * np.pi) / self.places.bin_rad).astype(np.int64),
                       self.places.n_bins - 1)
        return np.where(k >= 0, k + b, -1).astype(np.int32)

    def predict(self, action, bumped=None):
        r_deg, f_m = float(action[0]), float(action[1])
        rot_sd, fwd_sd = self.motion_noise.sd(r_deg, f_m)
        z = self._draw("normal", 2 * self.n).reshape(2, self.n).astype(np.float64)
        self._theta = self._theta + math.radians(r_deg) + math.radians(rot_sd) * z[0]
        c, s = np.cos(self._theta), np.sin(self._theta)
        f = np.maximum(0.0, f_m + fwd_sd * z[1])
        done = free_run_numpy(self._P[0], self._P[1], c, s, f, self.geometry[3],
                              self.geometry[1])
        self._P[0] += done * c
        self._P[1] += done * s
        self._P[2], self._P[3] = c, s
        self._cls = self._lookup(self._P[0], self._P[1], self._theta)
        hit = done < f
        if self.collision == "die":
            self._cls[hit] = -1
        elif self.collision == "bump" and bumped is not None:
            self._cls[hit != bool(bumped)] = -1

    def _update_once(self, rr):
        n, cls = self.n, self._cls
        alive = cls >= 0
        inc = np.where(alive, rr[np.maximum(cls, 0)], 0.0)
        score = self._P[4] + inc if self.carry else inc
        self._P[4] = score
        if self.weight == "score":
            w = score
        elif self.weight == "square":
            w = score * score
        elif self.weight == "exp":
            w = np.exp((score - (score[alive].max() if alive.any() else 0.0)) / self.tau)
        else:
            w = inc
        cum = np.cumsum(np.where(alive, w, 0.0))
        u0 = self._draw("uniform", 1)[0]
        if cum[-1] <= 0.0:
            cum = np.cumsum(alive.astype(np.float64))
            if cum[-1] == 0.0:
                return 0.0
        total = cum[-1]
        last = np.searchsorted(cum, total, side="left")
        u = (u0 + np.arange(n)) * (total / n)
        idx = np.minimum(np.searchsorted(cum, u, side="right"), last)
        self._P = self._P[:, idx]
        self._theta, self._cls = self._theta[idx], cls[idx]
        return total

    def class_scores(self):
        out = np.zeros(self.n_classes)
        alive = self._cls >= 0
        np.maximum.at(out, self._cls[alive], self._P[4][alive])
        return out


# ---------------------------------------------------------------- measurements

ACTIONS = [(r, f) for r in (0.0, 30.0, -30.0, 90.0, -90.0, 180.0) for f in (0.0, 0.5, 1.0)]


def simulated_rr(true_cls, neighbours, rng, p_correct=0.5, true_bonus=3.0,
                 neighbour_bonus=1.5):
    """Reciprocal ranks of a simulated classifier: N(0, 1) scores, +``true_bonus`` on the
    true class, +``neighbour_bonus`` on its spatial neighbours, and +10 on the true class with
    probability ``p_correct``, else on a neighbour (half the time) or a uniformly random
    class (so single-view top-1 is about ``p_correct``, and a wrong view still ranks the
    true class high)."""
    from egoloc.gcn import reciprocal_ranks
    k = len(neighbours)
    s = rng.standard_normal(k)
    s[neighbours[true_cls]] += neighbour_bonus
    s[true_cls] += true_bonus
    if rng.random() < p_correct:
        best = true_cls
    elif rng.random() < 0.5 and len(neighbours[true_cls]):
        best = rng.choice(neighbours[true_cls])
    else:
        best = rng.integers(k)
    s[best] += 10.0
    return reciprocal_ranks(s)


def class_neighbours(places):
    """Per class, the classes of the same or a 4-adjacent cell within one heading bin."""
    cen = places.class_centres()
    nb = places.n_bins
    b = np.arange(places.n_classes) % nb
    d = np.abs(cen[:, None, :2] - cen[None, :, :2]).sum(-1)
    db = np.abs(b[:, None] - b[None, :])
    near = (d <= places.cell_m * 1.001) & (np.minimum(db, nb - db) <= 1)
    np.fill_diagonal(near, False)
    return [np.flatnonzero(row) for row in near]


def synthetic_episodes(ws, places, n_episodes, seed, length=4):
    """Random start, ``length`` views, random ACTIONS between them executed by ``ws.step``
    with actuation noise; rr from ``simulated_rr``. Returns a list of (moves, rrs, true final
    class), a move being (commanded action, the robot's bump report)."""
    rng = np.random.default_rng(seed)
    neighbours = class_neighbours(places)
    episodes = []
    while len(episodes) < n_episodes:
        pose = ws.sample_free_poses(1, rng)[0]
        odos, rrs, truth = [], [], -1
        for t in range(length):
            truth = int(places.classify(pose)[0])
            if truth < 0:
                break
            rrs.append(simulated_rr(truth, neighbours, rng))
            if t < length - 1:
                action = ACTIONS[rng.integers(len(ACTIONS))]
                pose, info = ws.step(pose, action, rng)
                odos.append((action, info["collided"]))
        if truth >= 0 and len(rrs) == length:
            episodes.append((odos, rrs, truth))
    return episodes


ABLATION_VARIANTS = {
    "default (score, carry, stop at obstacles)": {},
    "weight=square": {"weight": "square"},
    "weight=exp tau=0.25": {"weight": "exp", "tau": 0.25},
    "weight=exp tau=1": {"weight": "exp", "tau": 1.0},
    "weight=latest": {"weight": "latest"},
    "scores reset each view": {"carry": False},
    "collision=die": {"collision": "die"},
    "collision=bump": {"collision": "bump"},
    "motion noise x2": {"motion_noise": MotionNoise(2.0, 0.06, 0.02, 0.1)},
}


def ablation(ws_name="ws801", n_episodes=200, seed=0, n_particles=10_000, variants=None):
    """Final top-1 accuracy of each RRPF variant on the same synthetic 4-view episodes.
    Returns {variant name: accuracy}; also 'single view' (the simulated classifier alone)."""
    from egoloc import workspace
    from egoloc.places import GridPlaces
    ws = workspace.load(ws_name)
    places = GridPlaces(ws)
    episodes = synthetic_episodes(ws, places, n_episodes, seed)
    out = {"single view": float(np.mean([np.argmax(rrs[-1]) == truth
                                         for _, rrs, truth in episodes]))}
    for name, kw in (variants or ABLATION_VARIANTS).items():
        pf = RRPF(ws, places, n_particles=n_particles, seed=seed, **kw)
        hits = 0
        for odos, rrs, truth in episodes:
            pf.reset()
            for t, rr in enumerate(rrs):
                if t:
                    pf.predict(*odos[t - 1])
                pf.update(rr)
            hits += pf.top1() == truth
        out[name] = hits / len(episodes)
    return out


def benchmark_update(n_particles=10_000, n_calls=1000, seed=0, ws_name="ws801"):
    """Time full cycles (predict + update + class_scores) after warm-up, Numba kernels and the
    NumPy peer side by side, on the odometry and rr of synthetic 4-view episodes (each
    episode starts, untimed, with reset and the first view's update). Returns microseconds
    per cycle (best and median wall time, median thread CPU time, which excludes time the
    process spent descheduled on a shared machine), the first cycle's seconds (construction,
    compile or cache load, one cycle) and the median wall-time ratio numpy / numba."""
    from egoloc import workspace
    from egoloc.places import GridPlaces
    ws = workspace.load(ws_name)
    places = GridPlaces(ws)
    episodes = synthetic_episodes(ws, places, 16, seed)
    out = {"n_particles": n_particles}
    for name, peer, calls in (("numba", RRPF, n_calls), ("numpy", NumpyRRPF, n_calls // 10)):
        t0 = time.perf_counter()
        pf = peer(ws, places, n_particles=n_particles, seed=seed)
        pf.predict(*episodes[0][0][0])
        pf.update(episodes[0][1][1])
        pf.class_scores()
        out[f"{name}_first_cycle_s"] = time.perf_counter() - t0
        times, cpu = np.empty(max(calls, 1)), np.empty(max(calls, 1))
        for i in range(len(times)):
            (odos, rrs, _), t = episodes[(i // 3) % len(episodes)], i % 3 + 1
            if t == 1:
                pf.reset()
                pf.update(rrs[0])
            t0, c0 = time.perf_counter(), time.thread_time()
            pf.predict(*odos[t - 1])
            pf.update(rrs[t])
            pf.class_scores()
            times[i], cpu[i] = time.perf_counter() - t0, time.thread_time() - c0
        out[f"{name}_best_us"] = float(times.min() * 1e6)
        out[f"{name}_median_us"] = float(np.median(times) * 1e6)
        out[f"{name}_cpu_median_us"] = float(np.median(cpu) * 1e6)
    out["numpy_over_numba"] = out["numpy_median_us"] / out["numba_median_us"]
    return out
