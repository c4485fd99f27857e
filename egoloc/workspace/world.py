"""``Workspace``: a box world with a camera and a disc robot (render, move, free space)."""
from __future__ import annotations

import numpy as np

from egoloc.workspace.layout import CEILING_Z, FLOOR, CEIL
from egoloc.workspace.motion import (FLAT_M, ROBOT_HEIGHT, ROBOT_RADIUS, MotionNoise,
                                     clearance_table, free_raster, free_run, wrap_angle)
from egoloc.workspace.render import Camera, render_labels, render_view, render_views, shade

RASTER_M = 0.05   # m, resolution of the free-space raster
# Bump when the apartments, the renderer, the noise model or the free space change what a pose
# looks like or where the robot can be: datasets carry it in their file name, so stale ones are
# never reused. 3: free space is the raster the filter uses (was: exact disc test).
# 4: richer apartments (furnished by rules, no copy-pasted rooms) and structured noise.
# 5: noise calibrated on validation views: no per-view whole-object swaps, fewer blobs, a
# wider boundary band. 6: every random draw of the noise model, the filter and the datasets
# from its own stream of egoloc.streams (they shared seed sequences before).
SIM_VERSION = 6


class FreeSpace:
    """The free-space raster every workspace offers: ``free_map`` (ny, nx) bool of cells of
    ``raster_res`` m from ``raster_origin``, and the place grid ``place_grid`` (cell m, bin
    deg) its places are made of."""

    place_grid = (2.0, 30.0)

    @property
    def raster_grid(self):
        """(x0 m, y0 m, 1 / raster_res 1/m, nx, ny): the raster as the kernels take it."""
        ny, nx = self.free_map.shape
        return (float(self.raster_origin[0]), float(self.raster_origin[1]),
                1.0 / self.raster_res, nx, ny)

    def is_free(self, x, y):
        """Robot centre on a free raster cell (the shared occupancy); scalar or array input."""
        x0, y0, inv_res, nx, ny = self.raster_grid
        ix = np.floor((np.asarray(x, np.float64) - x0) * inv_res)
        iy = np.floor((np.asarray(y, np.float64) - y0) * inv_res)
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        free = inside & self.free_map[np.where(inside, iy, 0).astype(np.int64),
                                      np.where(inside, ix, 0).astype(np.int64)]
        return bool(free) if np.ndim(free) == 0 else free


class Workspace(FreeSpace):
    """A closed box world with a camera and a disc robot.

    boxes: (n, 7) float64 rows (x0, y0, z0, x1, y1, z1, label), metres.

    Free space contract: ``free_map`` (ny, nx) bool, cells of ``raster_res`` m from
    ``raster_origin``, is the one occupancy of this world. A pose is free exactly when its
    raster cell is free; ``is_free``, ``sample_free_poses`` and ``step`` all use it, and so does
    the particle filter, so every pose the robot can hold is one the filter can hold. A raster
    cell is free only when the robot's disc fits everywhere inside it (``motion.free_raster``),
    so a free pose never overlaps an obstacle.
    """

    def __init__(self, boxes, name="custom", rooms=(), camera=Camera(),
                 motion_noise=MotionNoise()):
        self.boxes = np.ascontiguousarray(boxes, dtype=np.float64)
        if self.boxes.ndim != 2 or self.boxes.shape[1] != 7:
            raise ValueError(f"boxes must be (n, 7), got {self.boxes.shape}")
        self.name = name
        self.rooms = list(rooms)
        self.camera = camera
        self.motion_noise = motion_noise
        lab = self.boxes[:, 6]
        self.floors = np.ascontiguousarray(self.boxes[lab == FLOOR][:, [0, 1, 3, 4]])
        blocking = ((lab != FLOOR) & (lab != CEIL) & (self.boxes[:, 2] < ROBOT_HEIGHT)
                    & (self.boxes[:, 5] > FLAT_M))
        self.obstacles = np.ascontiguousarray(self.boxes[blocking][:, [0, 1, 3, 4]])
        self.extent = (self.boxes[:, 0].min(), self.boxes[:, 1].min(),
                       self.boxes[:, 3].max(), self.boxes[:, 4].max())
        x0, y0, x1, y1 = self.extent
        self.raster_origin = (x0, y0)
        self.raster_res = RASTER_M
        self.free_map = free_raster(x0, y0, int(np.ceil((x1 - x0) / RASTER_M)),
                                    int(np.ceil((y1 - y0) / RASTER_M)), RASTER_M,
                                    self.floors, self.obstacles, ROBOT_RADIUS)
        self.clearance = clearance_table(self.free_map)   # flat, for ``motion.free_run``
        self._occ_z = (0.0, CEILING_Z)

    def __repr__(self):
        return f"Workspace({self.name!r}, {len(self.boxes)} boxes, extent={self.extent})"

    def sample_free_poses(self, n, rng, batch=1024):
        """(n, 3) poses (x, y, theta) uniform over free space, theta uniform in [0, 2 pi).
        Draws fixed-size batches, so the first k poses are the same for every n >= k."""
        x0, y0, x1, y1 = self.extent
        parts, have = [], 0
        while have < n:
            xy = rng.uniform((x0, y0), (x1, y1), size=(batch, 2))
            th = rng.uniform(0, 2 * np.pi, size=batch)
            ok = self.is_free(xy[:, 0], xy[:, 1])
            parts.append(np.column_stack([xy[ok], th[ok]]))
            have += int(ok.sum())
        return np.vstack(parts)[:n] if parts else np.empty((0, 3))

    def render(self, x, y, theta):
        """Clean semantic view (H, W) uint8 of the pose; theta in radians."""
        return self.render_with_ids(x, y, theta)[0]

    def render_with_ids(self, x, y, theta):
        """Clean labels (H, W) uint8 and the index of the box seen at each pixel (int32; a
        transposed view of the ids as the renderer writes them, by column)."""
        cam = self.camera
        labels = np.empty((cam.height, cam.width), np.uint8)
        id_cols = np.empty((cam.width, cam.height), np.int32)
        render_labels(self.boxes, float(x), float(y), float(theta), cam.width, cam.height,
                      cam.focal, cam.eye_z, self._occ_z[0], self._occ_z[1], labels, id_cols)
        return labels, id_cols.T

    def render_many(self, poses, with_ids=False):
        """Clean views (n, H, W) uint8 of (n, 3) poses rendered in parallel (and box ids, as
        ``render_with_ids``)."""
        cam = self.camera
        poses = np.ascontiguousarray(poses, dtype=np.float64).reshape(-1, 3)
        labels = np.empty((len(poses), cam.height, cam.width), np.uint8)
        id_cols = np.empty((len(poses), cam.width, cam.height), np.int32)
        render_views(self.boxes, poses, cam.width, cam.height, cam.focal, cam.eye_z,
                     self._occ_z[0], self._occ_z[1], labels, id_cols)
        return (labels, id_cols.transpose(0, 2, 1)) if with_ids else labels

    def render_rgb(self, x, y, theta):
        """Picture for people (H, W, 3) uint8: label colours shaded by distance."""
        cam = self.camera
        labels = np.empty((cam.height, cam.width), np.uint8)
        ids = np.empty((cam.height, cam.width), np.int32)
        depth = np.empty((cam.height, cam.width), np.float32)
        render_view(self.boxes, float(x), float(y), float(theta), cam.width, cam.height,
                    cam.focal, cam.eye_z, self._occ_z[0], self._occ_z[1], labels, ids, depth,
                    True)
        return shade(labels, depth)

    def step(self, pose, action, rng=None):
        """Execute action (r deg, f m) from pose (x, y, theta) with actuation noise from ``rng``
        (none when rng is None); the drive stops before the first occupied raster cell
        (``motion.free_run``). Returns (new_pose, info): info holds the executed 'rotation'
        (rad) and 'forward' (m), the simulator's ground truth, which the filter never sees, and
        'collided' (the drive was cut short: what a bump sensor reports)."""
        r_deg, f_m = float(action[0]), float(action[1])
        if not (np.isfinite(r_deg) and np.isfinite(f_m) and f_m >= 0):
            raise ValueError(f"an action is (r deg, f m >= 0), both finite, got {action}")
        if rng is not None:
            rot_sd, fwd_sd = self.motion_noise.sd(r_deg, f_m)
            r_deg += rng.normal(0.0, rot_sd)
            if f_m > 0:
                f_m = max(0.0, f_m + rng.normal(0.0, fwd_sd))
        theta = float(wrap_angle(pose[2] + np.radians(r_deg)))
        c, s = np.cos(theta), np.sin(theta)
        x0, y0, inv_res, nx, ny = self.raster_grid
        done = free_run(float(pose[0]), float(pose[1]), c, s, f_m, self.clearance, nx, ny,
                        x0, y0, inv_res)
        info = {"rotation": float(np.radians(r_deg)), "forward": float(done),
                "collided": bool(done < f_m)}
        return np.array([pose[0] + c * done, pose[1] + s * done, theta]), info
