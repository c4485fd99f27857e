"""Place classes: the coarse partition of poses that classifiers and the filter rank.

``GridPlaces``: cells of ``cell_m`` metres from the workspace's lower-left corner times heading
bins of ``bin_deg`` degrees; a cell is a place when some free robot position lies inside it
(judged on the workspace's conservative 5 cm free-space raster). Class id = (index of the cell
among place cells, row-major from the lower-left) * n_bins + heading bin.

``KMeansPlaces``: the paper's unsupervised prototypes: KMeans over training viewpoints embedded
as (x, y, s cos theta, s sin theta); class = nearest centroid.

Both expose ``n_classes``, ``classify(poses) -> (n,) int64`` (-1 outside every class) and a
Numba lookup over flat arrays for the particle filter.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def grid_lookup(xs, ys, thetas, x0, y0, cell_m, bin_rad, n_bins, cell_table, out):
    """Class id of each pose into ``out``; ``cell_table`` (ny, nx) holds the place index of
    each grid cell or -1. Poses outside the grid or in a non-place cell get -1."""
    ny, nx = cell_table.shape
    two_pi = 2.0 * np.pi
    for i in range(xs.shape[0]):
        cx = int(np.floor((xs[i] - x0) / cell_m))
        cy = int(np.floor((ys[i] - y0) / cell_m))
        if cx < 0 or cy < 0 or cx >= nx or cy >= ny or cell_table[cy, cx] < 0:
            out[i] = -1
            continue
        th = thetas[i] % two_pi
        b = min(int(th / bin_rad), n_bins - 1)
        out[i] = cell_table[cy, cx] * n_bins + b


@njit(cache=True)
def nearest_centroid(points, centroids, out):
    """Index of the nearest centroid (squared Euclidean) for each row of ``points``."""
    for i in range(points.shape[0]):
        best, arg = np.inf, -1
        for k in range(centroids.shape[0]):
            d = 0.0
            for j in range(points.shape[1]):
                e = points[i, j] - centroids[k, j]
                d += e * e
            if d < best:
                best, arg = d, k
        out[i] = arg


def _as_poses(poses):
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    if poses.ndim == 1:
        poses = poses[None]
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"poses must be (n, 3) rows of (x, y, theta), got {poses.shape}")
    return poses


class GridPlaces:
    """Grid place classes of a workspace: ``cell_m`` m cells x ``bin_deg`` degree bins (None:
    the workspace's ``place_grid``, 2 m x 30 deg for the simulator)."""

    def __init__(self, ws, cell_m=None, bin_deg=None):
        cell_m = ws.place_grid[0] if cell_m is None else cell_m
        bin_deg = ws.place_grid[1] if bin_deg is None else bin_deg
        if cell_m <= 0:
            raise ValueError(f"cell_m must be > 0 m, got {cell_m}")
        n_bins = 360.0 / bin_deg if bin_deg > 0 else 0
        if bin_deg <= 0 or abs(n_bins - round(n_bins)) > 1e-9:
            raise ValueError(f"bin_deg must divide 360 (e.g. 30, 45, 90), got {bin_deg}")
        self.cell_m, self.bin_deg = float(cell_m), float(bin_deg)
        self.n_bins = int(round(n_bins))
        self.bin_rad = np.radians(self.bin_deg)
        x0, y0, x1, y1 = ws.extent
        self.origin = (float(x0), float(y0))
        nx = int(np.ceil((x1 - x0) / cell_m - 1e-9))
        ny = int(np.ceil((y1 - y0) / cell_m - 1e-9))
        # grid cell of every free raster cell centre
        fy, fx = np.nonzero(ws.free_map)
        rx0, ry0 = ws.raster_origin
        cx = np.floor((rx0 + (fx + 0.5) * ws.raster_res - x0) / cell_m).astype(np.int64)
        cy = np.floor((ry0 + (fy + 0.5) * ws.raster_res - y0) / cell_m).astype(np.int64)
        has_free = np.zeros((ny, nx), bool)
        has_free[np.clip(cy, 0, ny - 1), np.clip(cx, 0, nx - 1)] = True
        self.cell_table = np.full((ny, nx), -1, np.int64)
        self.cell_table[has_free] = np.arange(has_free.sum())   # row-major from lower-left
        self.n_cells = int(has_free.sum())
        self.n_classes = self.n_cells * self.n_bins

    def classify(self, poses):
        """(n,) int64 class ids of (n, 3) poses; -1 outside every class."""
        poses = _as_poses(poses)
        out = np.empty(len(poses), np.int64)
        grid_lookup(poses[:, 0], poses[:, 1], poses[:, 2], self.origin[0], self.origin[1],
                    self.cell_m, self.bin_rad, self.n_bins, self.cell_table, out)
        return out

    def class_centres(self):
        """(K, 3) pose at the centre of each class: cell centre and bin-centre heading."""
        cy, cx = np.nonzero(self.cell_table >= 0)
        order = np.argsort(self.cell_table[cy, cx])
        cx, cy = cx[order], cy[order]
        k = np.arange(self.n_classes)
        cell, b = k // self.n_bins, k % self.n_bins
        return np.column_stack([self.origin[0] + (cx[cell] + 0.5) * self.cell_m,
                                self.origin[1] + (cy[cell] + 0.5) * self.cell_m,
                                (b + 0.5) * self.bin_rad])

    def describe(self):
        """Plain-dict description for checkpoints and configs."""
        return {"kind": "grid", "cell_m": self.cell_m, "bin_deg": self.bin_deg,
                "n_classes": self.n_classes}


class KMeansPlaces:
    """Unsupervised prototype places: KMeans over viewpoints (x, y, s cos theta, s sin theta).

    n_classes: the K asked for (default: the 2 m x 30 deg grid's class count of the
    workspace); the fitted K is the ``n_classes`` property, the number of centroids.
    heading_scale: s in metres per radian; default cell_m / bin_rad = 2 / (pi/6) = 3.82, so
    a 30 degree turn weighs like a 2 m step, matching the grid's resolution.
    """

    def __init__(self, n_classes=None, heading_scale=2.0 / np.radians(30.0), seed=0):
        self.requested_classes = n_classes
        self.heading_scale = heading_scale
        self.seed = seed

    @property
    def n_classes(self):
        """K of the fitted partition (AttributeError before ``fit``)."""
        return len(self.centroids_)

    def embed(self, poses):
        poses = _as_poses(poses)
        s = self.heading_scale
        return np.column_stack([poses[:, 0], poses[:, 1], s * np.cos(poses[:, 2]),
                                s * np.sin(poses[:, 2])])

    def fit(self, poses, ws=None):
        """Cluster training viewpoints (n, 3); K defaults to GridPlaces(ws).n_classes."""
        from sklearn.cluster import KMeans
        k = self.requested_classes
        k = GridPlaces(ws).n_classes if k is None else k
        if k < 1 or k > len(poses):
            raise ValueError(f"K must be in 1..{len(poses)} (number of viewpoints), got {k}")
        km = KMeans(n_clusters=k, n_init=1, random_state=self.seed).fit(self.embed(poses))
        self.centroids_ = np.ascontiguousarray(km.cluster_centers_)
        return self

    def classify(self, poses):
        """(n,) int64 nearest-centroid class of (n, 3) poses."""
        pts = self.embed(poses)
        out = np.empty(len(pts), np.int64)
        nearest_centroid(pts, self.centroids_, out)
        return out

    def describe(self):
        return {"kind": "kmeans", "n_classes": int(self.n_classes),
                "heading_scale": float(self.heading_scale), "seed": int(self.seed),
                "centroids": self.centroids_.tolist()}
