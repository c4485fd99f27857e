"""Free space, actions and the drive.

Geometry: a position is clear when it lies on the floor and the robot's disc (radius 0.1 m)
touches no obstacle, i.e. no box other than the floor that starts below ``ROBOT_HEIGHT`` and
rises above ``FLAT_M`` (rugs are driven over). ``free_raster`` turns that into the one
occupancy the robot and its particle filter share: a 5 cm cell is free only if every position
inside it is clear. A position is free when its raster cell is free.

An action is (rotate r degrees counter-clockwise, then drive forward f metres). ``free_run``
walks the drive's straight path cell by cell (exactly: every raster cell the segment touches is
visited) and stops just before the first occupied cell, so no point of a path ever lies on an
occupied cell. The robot's ``Workspace.step`` moves by it; the particle filter moves by
``drive``, equal to it to the last bit and O(1) for most drives: ``run_table`` holds, per
raster cell and direction bin, what every drive from there meets (a free run, or the lines of
occupied cells it stops at). docs/design/speed-filter.md.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

ROBOT_RADIUS = 0.1   # m
ROBOT_HEIGHT = 1.5   # m; boxes starting above this height do not block the robot
FLAT_M = 0.05        # m; boxes no taller than this (rugs) do not block the robot
STOP_GAP_M = 1e-6    # m: a blocked drive stops this short of the occupied cell's edge
RUN_BINS = 64        # direction bins of ``run_table``: 16 per quadrant (``run_bin``)
RUN_STEP_M = 2.0 ** -7   # m, the unit of ``run_table``; it holds up to 255 units (1.99 m)
RUN_SLACK = 1e-9     # m and rad: what ``run_table`` grows cells and bins by, for rounding


@njit(cache=True)
def point_free(x, y, floors, obstacles, radius):
    """True when (x, y) lies on a floor rectangle and is >= radius from every obstacle
    rectangle; ``floors``/``obstacles`` are (n, 4) arrays of (x0, y0, x1, y1)."""
    on_floor = False
    for i in range(floors.shape[0]):
        if floors[i, 0] <= x <= floors[i, 2] and floors[i, 1] <= y <= floors[i, 3]:
            on_floor = True
            break
    if not on_floor:
        return False
    r2 = radius * radius
    for i in range(obstacles.shape[0]):
        dx = max(obstacles[i, 0] - x, 0.0, x - obstacles[i, 2])
        dy = max(obstacles[i, 1] - y, 0.0, y - obstacles[i, 3])
        if dx * dx + dy * dy < r2:
            return False
    return True


@njit(cache=True)
def free_raster(x0, y0, nx, ny, res, floors, obstacles, radius):
    """Conservative free-space raster (ny, nx): a cell is free only if every position inside
    it is free, i.e. its centre is free with the radius grown by half the cell diagonal."""
    grow = radius + res * np.sqrt(0.5)
    out = np.zeros((ny, nx), np.bool_)
    for j in range(ny):
        for i in range(nx):
            out[j, i] = point_free(x0 + (i + 0.5) * res, y0 + (j + 0.5) * res,
                                   floors, obstacles, grow)
    return out


def clearance_table(free_map):
    """(ny * nx,) int32 flat over the raster: -1 on occupied cells, else the largest k >= 0
    such that every cell within Chebyshev distance k is free (the raster's outside counts as
    occupied). A position in a cell of clearance k can move up to k cells in any direction
    without leaving free cells."""
    from scipy import ndimage
    padded = np.pad(np.asarray(free_map, bool), 1)
    d = ndimage.distance_transform_cdt(padded, metric="chessboard")[1:-1, 1:-1]
    return np.where(free_map, d - 1, -1).astype(np.int32).ravel()


@njit(cache=True, inline="always")
def free_run(x, y, c, s, distance, clear, nx, ny, x0, y0, inv_res):
    """Metres (<= ``distance``) that a drive from (x, y) along the unit vector (c, s) covers
    before the first occupied raster cell; 0 from an occupied or off-raster start or a
    non-finite distance. Clear stretches are jumped by the clearance table, the rest walked
    cell boundary by boundary; a blocked drive stops ``STOP_GAP_M`` short of the blocking
    cell. The end point, computed as callers do (x + t c, y + t s), is checked last: where
    rounding puts it on an occupied cell the drive backs off until it is not."""
    return walk_on(x, y, c, s, distance, 0.0, clear, nx, ny, x0, y0, inv_res)


@njit(cache=True, inline="always")
def walk_on(x, y, c, s, distance, t, clear, nx, ny, x0, y0, inv_res):
    """``free_run`` of a drive whose path touches only free cells before ``t`` m."""
    return _end_free(x, y, c, s, _walk(x, y, c, s, distance, t, clear, nx, ny, x0, y0, inv_res),
                     clear, nx, ny, x0, y0, inv_res)


@njit(cache=True, inline="always", error_model="numpy")
def drive(x, y, c, s, distance, runs, clear, nx, ny, x0, y0, inv_res):
    """``free_run``, equal to it: in O(1) where the entry of the ``run_table`` ``runs`` for the
    start cell and heading knows the answer (``table_run``), else walked on from the entry's
    free run."""
    entry = runs[run_index(x, y, c, s, nx, ny, x0, y0, inv_res)]
    done = table_run(x, y, c, s, distance, entry, x0, y0, inv_res)
    return done if done >= 0.0 else walk_on(x, y, c, s, distance, free_bound(entry), clear,
                                            nx, ny, x0, y0, inv_res)


@njit(cache=True, inline="always")
def run_index(x, y, c, s, nx, ny, x0, y0, inv_res):
    """Index into a ``run_table`` of the start (x, y) (the off-raster row when off it) and
    the heading's ``run_bin``."""
    return raster_cell(x, y, (x0, y0, inv_res, nx, ny)) * np.int32(RUN_BINS) + run_bin(c, s)


@njit(cache=True, inline="always", error_model="numpy")
def table_run(x, y, c, s, distance, entry, x0, y0, inv_res):
    """``free_run``'s answer where the ``run_table`` ``entry`` of the start cell and heading
    gives it, else -1. It does for a finite ``distance`` within the entry's free run, and
    where the entry names the lines that every such drive crosses into first: the drive
    stops STOP_GAP_M before the first crossing, computed as ``free_run`` computes it, or ends
    short of it (but within 1e-6 m of it, -1: rounding may put the end point on a line).
    Those end points lie on cells that the table has seen free, so free_run's end-point check
    passes. Branch free."""
    res = 1.0 / inv_res
    entry = np.int32(entry)
    ex, ey = entry & np.int32(63), (entry >> np.int32(6)) & np.int32(63)
    ix, iy = _int32((x - x0) * inv_res), _int32((y - y0) * inv_res)   # on the raster
    tx = (x0 + ((ix + ex) if c > 0.0 else (ix + np.int32(1) - ex)) * res - x) / c
    ty = (y0 + ((iy + ey) if s > 0.0 else (iy + np.int32(1) - ey)) * res - y) / s
    t = min(tx if ex else np.inf, ty if ey else np.inf)   # as free_run computes a crossing
    stop = max(0.0, t - STOP_GAP_M)
    clear_of = distance if t - distance >= 1e-6 else -1.0
    at_line = stop if t <= distance else clear_of
    short = distance if distance <= (entry & 255) * RUN_STEP_M else -1.0
    done = at_line if entry >= 32768 else short
    return done if (distance > 0.0) & (distance < np.inf) else -1.0


@njit(cache=True, inline="always")
def free_bound(entry):
    """The free run (m) of a ``run_table`` entry: where a walk may start."""
    return (entry & 255) * RUN_STEP_M if entry < 32768 else 0.0


@njit(cache=True, inline="always")
def _end_free(x, y, c, s, t, clear, nx, ny, x0, y0, inv_res):
    """``t``, backed off by ``STOP_GAP_M`` up to 4 times until x + t c, y + t s lies on a
    free cell (0 if it never does)."""
    for _ in range(4):
        if _cell_free(x + t * c, y + t * s, clear, nx, ny, x0, y0, inv_res):
            return t
        t = max(0.0, t - STOP_GAP_M)
    return 0.0


@njit(cache=True, inline="always")
def run_bin(c, s):
    """Direction bin (0 .. RUN_BINS - 1) of the unit vector (c, s): its quadrant q by the signs
    ``free_run`` steps by (c > 0, s > 0: 0 north-east, 1 north-west, 2 south-west, 3
    south-east), then 16 equal bins of the fraction u = |s| / (|c| + |s|) (q even) or |c| /
    (|c| + |s|) (q odd), which grows with the angle q pi / 2 + atan2(u, 1 - u)."""
    north = s > 0.0
    q = np.int32(2 * (1 - north) + ((c > 0.0) ^ north))
    ac, as_ = abs(c), abs(s)
    u = (ac if q & 1 else as_) / (ac + as_)
    return q * np.int32(16) + min(_int32(u * 16.0), np.int32(15))


@njit(cache=True, error_model="numpy")
def raster_cell(x, y, grid):
    """Flat index of the free-raster cell holding (x, y), or nx * ny (the table's sentinel)
    off the raster; grid = (x0 m, y0 m, 1 / resolution 1/m, nx, ny)."""
    x0, y0, inv_res, nx, ny = grid
    fx = (x - x0) * inv_res
    fy = (y - y0) * inv_res
    inside = (fx >= 0.0) & (fx < nx) & (fy >= 0.0) & (fy < ny)
    j = _int32(min(max(fy, 0.0), ny - 1.0)) * np.int32(nx) + _int32(min(max(fx, 0.0), nx - 1.0))
    return j if inside else np.int32(nx * ny)


@njit(cache=True, inline="always")
def _int32(v):
    """int32 of a float in int32 range, truncated: as int(), in a form loops vectorise
    (AVX2 converts and multiplies packed int32, not int64)."""
    return np.int32(v)


@njit(cache=True, inline="always")
def _cell_free(x, y, clear, nx, ny, x0, y0, inv_res):
    """The raster cell of (x, y) is free (off the raster: no)."""
    j = raster_cell(x, y, (x0, y0, inv_res, nx, ny))
    return j < nx * ny and clear[j] >= 0


@njit(cache=True, inline="always")
def _walk(x, y, c, s, distance, t, clear, nx, ny, x0, y0, inv_res):
    """``free_run`` before its end-point check, from ``t`` m along the path on (0: from the
    start; more only when every cell the path touches before t is free)."""
    res = 1.0 / inv_res
    ix = int(np.floor((x + t * c - x0) * inv_res))
    iy = int(np.floor((y + t * s - y0) * inv_res))
    if not distance > 0.0 or not np.isfinite(distance) or ix < 0 or iy < 0 or ix >= nx \
            or iy >= ny or clear[iy * nx + ix] < 0:
        return 0.0
    sx = 1 if c > 0.0 else -1
    sy = 1 if s > 0.0 else -1
    while True:
        k = clear[iy * nx + ix]
        if k > 0:                         # every cell within k is free: jump
            t = min(distance, t + k * res * (1.0 - 1e-9))
            if t >= distance:
                return distance
            ix = int(np.floor((x + t * c - x0) * inv_res))
            iy = int(np.floor((y + t * s - y0) * inv_res))
            continue
        tx = (x0 + (ix + (sx > 0)) * res - x) / c if c != 0.0 else np.inf
        ty = (y0 + (iy + (sy > 0)) * res - y) / s if s != 0.0 else np.inf
        t_next = min(tx, ty)
        if t_next > distance:
            return distance
        jx = ix + sx if tx <= ty else ix
        jy = iy + sy if ty <= tx else iy
        blocked = jx < 0 or jy < 0 or jx >= nx or jy >= ny or clear[jy * nx + jx] < 0
        if tx == ty and not blocked:      # through a corner: both side cells must be free
            blocked = clear[iy * nx + jx] < 0 or clear[jy * nx + ix] < 0
        if blocked:                       # every point before t_next lies on a free cell
            return max(0.0, t_next - STOP_GAP_M)
        ix, iy, t = jx, jy, max(t, t_next)


def run_table(free_map, res):
    """(ny * nx + 1) * RUN_BINS uint16, flat: per raster cell and direction bin (the last
    row: off the raster), what every drive from a position in the cell with a heading in the
    bin meets; 0 on occupied cells and off the raster. Bit 15 clear: bits 0-7 are a free run,
    in units of RUN_STEP_M (at most 255), that no such path exceeds before it touches an
    occupied cell (the raster's outside counts as occupied). Bit 15 set: bits 0-5 (ex) and
    6-11 (ey) name the lines of cells ex columns and ey rows ahead of the cell (0: none)
    that every such path crosses into an occupied cell of, at the first of them it reaches,
    before it touches any other occupied cell, so ``free_run`` stops at that crossing.

    Cell o can be touched by the path from cell s along u only after the smallest t with
    t u in the square (o - s) +- res (both grown by RUN_SLACK), minimised over the bin's arc
    (grown by RUN_SLACK); cells on a side of s that the heading's signs never step to
    (``free_run`` moves only along the signs of c and s) are never touched."""
    from scipy import ndimage
    free = np.ascontiguousarray(free_map, np.bool_)
    outside = ~np.pad(free, 1)
    edge = outside & ndimage.binary_dilation(~outside, np.ones((3, 3), bool))
    edge_xy = np.argwhere(edge)[:, ::-1] - 1      # (x, y) of occupied cells by free ones
    return _run_table(free, edge_xy, float(res), int(255 * RUN_STEP_M / res) + 2)


@njit(cache=True, inline="always")
def _blocked(free, jx, jy):
    """Raster cell (jx, jy) is occupied or off the raster."""
    ny, nx = free.shape
    return jx < 0 or jy < 0 or jx >= nx or jy >= ny or not free[jy, jx]


@njit(cache=True)
def _run_table(free, edge, res, reach):
    """``run_table`` on the (ny, nx) raster ``free``; ``edge`` (m, 2): (x, y) of the occupied
    cells (off the raster too) next to free ones; ``reach``: cells beyond this Chebyshev
    offset cannot be touched within the cap."""
    ny, nx = free.shape
    out = np.zeros((ny * nx + 1) * RUN_BINS, np.uint16)
    cap = 255 * RUN_STEP_M
    side = 2 * reach + 1
    di = np.empty(side * side, np.int64)
    dj = np.empty(side * side, np.int64)
    hit = np.empty(side * side)
    arc = np.empty(4)
    for b in range(RUN_BINS):
        q, m = b // 16, b % 16
        lo = q * 0.5 * np.pi + np.arctan2(m / 16.0, 1.0 - m / 16.0) - RUN_SLACK
        hi = q * 0.5 * np.pi + np.arctan2((m + 1) / 16.0, 1.0 - (m + 1) / 16.0) + RUN_SLACK
        sx = 1 if q == 0 or q == 3 else -1
        sy = 1 if q <= 1 else -1
        k = 0
        for oy in range(-reach, reach + 1):
            for ox in range(-reach, reach + 1):
                if ox * sx < 0 or oy * sy < 0 or (ox == 0 and oy == 0):
                    continue
                t = _cone_box(lo, hi, (ox - 1) * res - RUN_SLACK, (ox + 1) * res + RUN_SLACK,
                              (oy - 1) * res - RUN_SLACK, (oy + 1) * res + RUN_SLACK)
                if t < cap:
                    di[k], dj[k], hit[k] = ox, oy, t
                    k += 1
        order = np.argsort(hit[:k])
        odi, odj, ohit = di[order] * sx, dj[order] * sy, hit[order]   # offsets ahead
        # the first offset of each cell that holds an occupied cell, from the occupied cells
        # next to free ones: a path meets any other occupied cell at or after one of those
        near = np.full(ny * nx, k, np.int32)
        for j in range(edge.shape[0]):
            bx, by = edge[j, 0], edge[j, 1]
            for o in range(k):
                jx, jy = bx - sx * odi[o], by - sy * odj[o]
                if 0 <= jx < nx and 0 <= jy < ny:
                    near[jy * nx + jx] = min(near[jy * nx + jx], o)
        arc[:] = np.cos(lo) * sx, np.cos(hi) * sx, np.sin(lo) * sy, np.sin(hi) * sy
        for iy in range(ny):
            for ix in range(nx):
                if not free[iy, ix]:
                    continue
                o = near[iy * nx + ix]
                if o < k:                 # the first occupied offset, ties included
                    o = np.searchsorted(ohit, ohit[o])
                    while not _blocked(free, ix + sx * odi[o], iy + sy * odj[o]):
                        o += 1
                run = ohit[o] if o < k else cap
                entry = min(255, max(0, int(np.floor((run - RUN_SLACK) / RUN_STEP_M))))
                if o < k:
                    entry = _line_entry(free, ix, iy, sx, sy, arc, odi, odj, ohit, o, k, res,
                                        entry)
                out[(iy * nx + ix) * RUN_BINS + b] = entry
    return out


@njit(cache=True, inline="always")
def _line_entry(free, ix, iy, sx, sy, arc, odi, odj, ohit, o, k, res, entry):
    """The ``run_table`` entry naming lines for cell (ix, iy) in the bin (``_lines_ahead``'s
    arguments), else ``entry``: a line through the first occupied offset o, alone or with a
    line through the first occupied offset that a path touches before it."""
    for axis in range(2):
        ex, ey = (odi[o], 0) if axis == 0 else (0, odj[o])
        if ex + ey == 0:
            continue
        p = _lines_ahead(free, ix, iy, sx, sy, ex, ey, arc, odi, odj, ohit, o, k, res)
        if p == k:
            return 32768 + ex + 64 * ey
        if p < 0:
            continue
        ex, ey = (ex, odj[p]) if axis == 0 else (odi[p], ey)
        if ex > 0 and ey > 0 and _lines_ahead(free, ix, iy, sx, sy, ex, ey, arc, odi, odj,
                                              ohit, o, k, res) == k:
            return 32768 + ex + 64 * ey
    return entry


@njit(cache=True)
def _lines_ahead(free, ix, iy, sx, sy, ex, ey, arc, odi, odj, ohit, o, k, res):
    """Whether every path from cell (ix, iy) with a heading in the bin crosses, at the first
    of them it reaches, the line of cells ex columns ahead or the line ey rows ahead (0: no
    such line; ahead: along the signs sx, sy) into an occupied cell, before it touches any
    other occupied cell: k if so, else the index of the first occupied offset touched before
    the lines, or -1 (no such offset: a line has a gap or lies too far). ``arc``: the
    heading's components along sx and sy at the bin's two arc ends; offsets (odi, odj)
    (ahead along sx, sy) sorted by touch distance ohit, the k of the bin (all touched before
    the cap), none before o occupied."""
    far = np.inf                                  # m: the farthest first crossing
    for e, ua, ub in ((ex, arc[0], arc[1]), (ey, arc[2], arc[3])):
        if e > 0:
            if min(ua, ub) <= 0.0:
                return -1
            far = min(far, (e * res + RUN_SLACK) / min(ua, ub))
    if far >= 255 * RUN_STEP_M:                   # beyond the offsets listed
        return -1
    for axis in range(2):                         # every cell where a path crosses a line
        e, other = (ex, ey) if axis == 0 else (ey, ex)
        if e == 0:
            continue
        ua, ub, va, vb = (arc[0], arc[1], arc[2], arc[3]) if axis == 0 else (
            arc[2], arc[3], arc[0], arc[1])
        lo, hi = np.inf, -np.inf                  # how far across the crossings lie, ahead
        for d in ((e - 1) * res - RUN_SLACK, e * res + RUN_SLACK):
            for r in (va / ua, vb / ub):
                lo, hi = min(lo, d * r), max(hi, d * r)
        for w in range(int(np.floor((lo - RUN_SLACK) / res)),
                       int(np.floor((hi + res + RUN_SLACK) / res)) + 1):
            if other > 0 and w > other:           # past the other line: crossed it first
                break
            jx, jy = (e, w) if axis == 0 else (w, e)
            if not _blocked(free, ix + sx * jx, iy + sy * jy):
                return -1
    for p in range(o, k):                         # nothing occupied before the lines
        if ohit[p] > far:
            break
        if (ex == 0 or odi[p] < ex) and (ey == 0 or odj[p] < ey) and _blocked(
                free, ix + sx * odi[p], iy + sy * odj[p]):
            return p
    return k


@njit(cache=True)
def _cone_box(lo, hi, x0, x1, y0, y1):
    """Smallest t >= 0 with t (cos a, sin a) in the box [x0, x1] x [y0, y1] over the angles a
    in [lo, hi] (hi - lo < pi); inf if none. The minimum of |p| over the convex set box and
    cone lies at the box's point nearest the origin when that is in the cone, else on one of
    the cone's edges."""
    px, py = min(max(0.0, x0), x1), min(max(0.0, y0), y1)
    if px == 0.0 and py == 0.0:
        return 0.0
    if (np.arctan2(py, px) - lo) % (2.0 * np.pi) <= hi - lo:
        return np.hypot(px, py)
    return min(_ray_box(np.cos(lo), np.sin(lo), x0, x1, y0, y1),
               _ray_box(np.cos(hi), np.sin(hi), x0, x1, y0, y1))


@njit(cache=True)
def _ray_box(ux, uy, x0, x1, y0, y1):
    """Smallest t >= 0 with t (ux, uy) in the box [x0, x1] x [y0, y1]; inf if none."""
    enter, leave = 0.0, np.inf
    for u, a, b in ((ux, x0, x1), (uy, y0, y1)):
        if u == 0.0:
            if not a <= 0.0 <= b:
                return np.inf
        else:
            ta, tb = a / u, b / u
            enter, leave = max(enter, min(ta, tb)), min(leave, max(ta, tb))
    return enter if enter <= leave else np.inf


@dataclass(frozen=True)
class MotionNoise:
    """Gaussian actuation noise. Executed rotation = r + N(0, rot_abs_deg + rot_rel * |r|)
    degrees; executed drive = f + N(0, fwd_abs_m + fwd_rel * f) metres (f > 0 only)."""
    rot_abs_deg: float = 1.0
    rot_rel: float = 0.03
    fwd_abs_m: float = 0.01
    fwd_rel: float = 0.05

    def __post_init__(self):
        for name in ("rot_abs_deg", "rot_rel", "fwd_abs_m", "fwd_rel"):
            v = getattr(self, name)
            if not (v >= 0 and np.isfinite(v)):
                raise ValueError(f"MotionNoise.{name} must be a finite number >= 0, got {v}")

    def sd(self, rot_deg, fwd_m):
        """(rotation sd deg, drive sd m) of the action (rot_deg, fwd_m); no drive noise when
        fwd_m is 0."""
        return (self.rot_abs_deg + self.rot_rel * abs(rot_deg),
                self.fwd_abs_m + self.fwd_rel * abs(fwd_m) if fwd_m != 0 else 0.0)


def wrap_angle(theta):
    """Angle(s) wrapped into [0, 2 pi)."""
    return np.mod(theta, 2 * np.pi)


def angle_gap(a, b):
    """Unsigned difference(s) of angles a and b (rad), in [0, pi]."""
    d = np.mod(np.asarray(a, np.float64) - b, 2 * np.pi)
    return np.minimum(d, 2 * np.pi - d)
