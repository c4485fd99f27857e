"""Free space, actions and the drive.

Geometry: a position is clear when it lies on the floor and the robot's disc (radius 0.1 m)
touches no obstacle, i.e. no box other than the floor that starts below ``ROBOT_HEIGHT`` and
rises above ``FLAT_M`` (rugs are driven over). ``free_raster`` turns that into the one
occupancy the robot and its particle filter share: a 5 cm cell is free only if every position
inside it is clear. A position is free when its raster cell is free.

An action is (rotate r degrees counter-clockwise, then drive forward f metres). ``free_run``
walks the drive's straight path cell by cell (exactly: every raster cell the segment touches is
visited) and stops just before the first occupied cell, so no point of a path ever lies on an
occupied cell. The robot's ``Workspace.step`` and every particle of the filter move by it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

ROBOT_RADIUS = 0.1   # m
ROBOT_HEIGHT = 1.5   # m; boxes starting above this height do not block the robot
FLAT_M = 0.05        # m; boxes no taller than this (rugs) do not block the robot
STOP_GAP_M = 1e-6    # m: a blocked drive stops this short of the occupied cell's edge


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
    t = _walk(x, y, c, s, distance, clear, nx, ny, x0, y0, inv_res)
    for _ in range(4):
        if _cell_free(x + t * c, y + t * s, clear, nx, ny, x0, y0, inv_res):
            return t
        t = max(0.0, t - STOP_GAP_M)
    return 0.0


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


@njit(cache=True, inline="always")
def _cell_free(x, y, clear, nx, ny, x0, y0, inv_res):
    """The raster cell of (x, y) is free (off the raster: no)."""
    j = raster_cell(x, y, (x0, y0, inv_res, nx, ny))
    return j < nx * ny and clear[j] >= 0


@njit(cache=True, inline="always")
def _walk(x, y, c, s, distance, clear, nx, ny, x0, y0, inv_res):
    """``free_run`` before its end-point check."""
    res = 1.0 / inv_res
    ix, iy = int(np.floor((x - x0) * inv_res)), int(np.floor((y - y0) * inv_res))
    if not distance > 0.0 or not np.isfinite(distance) or ix < 0 or iy < 0 or ix >= nx \
            or iy >= ny or clear[iy * nx + ix] < 0:
        return 0.0
    sx = 1 if c > 0.0 else -1
    sy = 1 if s > 0.0 else -1
    t = 0.0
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
