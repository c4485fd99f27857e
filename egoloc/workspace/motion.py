"""Free space, actions and odometry.

A robot position is free when it lies on the floor and its disc (radius 0.1 m) touches no
obstacle, i.e. no box other than the floor that starts below ``ROBOT_HEIGHT`` and rises
above ``FLAT_M`` (rugs are driven over). An action is
(rotate r degrees counter-clockwise, then drive forward f metres); the drive stops at the last
free position along the path, so the robot never ends inside an obstacle.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

ROBOT_RADIUS = 0.1   # m
ROBOT_HEIGHT = 1.5   # m; boxes starting above this height do not block the robot
FLAT_M = 0.05        # m; boxes no taller than this (rugs) do not block the robot
STEP_M = 0.01        # m, resolution of the collision walk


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
def points_free(xs, ys, floors, obstacles, radius):
    """Vectorised ``point_free`` over arrays of positions."""
    out = np.empty(xs.shape[0], np.bool_)
    for i in range(xs.shape[0]):
        out[i] = point_free(xs[i], ys[i], floors, obstacles, radius)
    return out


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


@njit(cache=True)
def drive(x, y, theta, distance, floors, obstacles, radius, step):
    """Drive ``distance`` m along ``theta`` from (x, y); stop at the last free position.
    Returns (x, y, distance actually driven)."""
    c, s = np.cos(theta), np.sin(theta)
    n = int(np.ceil(distance / step))
    done = 0.0
    for k in range(1, n + 1):
        d = min(k * step, distance)
        if not point_free(x + c * d, y + s * d, floors, obstacles, radius):
            break
        done = d
    return x + c * done, y + s * done, done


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
            if getattr(self, name) < 0:
                raise ValueError(f"MotionNoise.{name} must be >= 0, got {getattr(self, name)}")


def noise_sd(noise, rot, fwd):
    """(rotation sd, drive sd) of one motion: rot_abs + rot_rel * |rot|, and fwd_abs +
    fwd_rel * |fwd| (0 without a drive); ``noise`` = (rot_abs, rot_rel, fwd_abs, fwd_rel) in
    the units of ``rot`` and ``fwd``. Shared by the actuation (degrees) and the filter (rad)."""
    rot_abs, rot_rel, fwd_abs, fwd_rel = noise
    return rot_abs + rot_rel * abs(rot), (fwd_abs + fwd_rel * abs(fwd)) if fwd != 0.0 else 0.0


def wrap_angle(theta):
    """Angle(s) wrapped into [0, 2 pi)."""
    return np.mod(theta, 2 * np.pi)
