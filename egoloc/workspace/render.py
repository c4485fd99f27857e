"""Numba ray-caster for semantic views of box worlds.

The boxes are vertical prisms, so each image column is one 2-D ray in the floor plane: the
boxes it crosses are found once per column, sorted by entry distance, cut at the first
floor-to-ceiling box (nothing behind it can be seen), and every pixel of the column then takes
the label of the first box its 3-D ray enters. Camera conventions: docs/design/workspace.md.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from egoloc.labels import LABEL_COLORS


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: image size (px), horizontal field of view (deg), eye height (m)."""
    width: int = 256
    height: int = 256
    hfov_deg: float = 90.0
    eye_z: float = 1.5

    def __post_init__(self):
        if self.width < 1 or self.height < 2 or self.height % 2:
            raise ValueError(f"a camera needs width >= 1 and an even height >= 2 px (no image "
                             f"row may look exactly at the horizon), got {self.width} x "
                             f"{self.height}")

    @property
    def focal(self):
        """Focal length in pixels: (W/2) / tan(hfov/2)."""
        return (self.width / 2) / np.tan(np.radians(self.hfov_deg) / 2)


@njit(cache=True)
def _ray_hits_box(x, y, dx, dy, bx0, by0, bx1, by1):
    """True when the 2-D ray from (x, y) along (dx, dy) meets the rectangle."""
    lo, hi = 0.0, np.inf
    if dx != 0.0:
        ta, tb = (bx0 - x) / dx, (bx1 - x) / dx
        lo, hi = max(lo, min(ta, tb)), min(hi, max(ta, tb))
    elif x < bx0 or x > bx1:
        return False
    if dy != 0.0:
        ta, tb = (by0 - y) / dy, (by1 - y) / dy
        lo, hi = max(lo, min(ta, tb)), min(hi, max(ta, tb))
    elif y < by0 or y > by1:
        return False
    return lo <= hi


@njit(cache=True)
def _view_boxes(boxes, x, y, c, s, half_fov_tan):
    """Indices of boxes that meet the horizontal view wedge: a box holds the camera, or has
    a corner inside the wedge, or else its outline must cross one of the wedge's edge rays."""
    n = boxes.shape[0]
    keep = np.empty(n, np.int64)
    m = 0
    for b in range(n):
        x0, y0, x1, y1 = boxes[b, 0], boxes[b, 1], boxes[b, 3], boxes[b, 4]
        inside = x0 <= x <= x1 and y0 <= y <= y1
        k = 0
        while not inside and k < 4:
            px = (x0 if k % 2 == 0 else x1) - x
            py = (y0 if k < 2 else y1) - y
            fwd = px * c + py * s
            inside = fwd > 0 and abs(-px * s + py * c) <= fwd * half_fov_tan
            k += 1
        if not inside:
            for side in (-1.0, 1.0):
                ex = c - side * half_fov_tan * s
                ey = s + side * half_fov_tan * c
                if _ray_hits_box(x, y, ex, ey, x0, y0, x1, y1):
                    inside = True
        if inside:
            keep[m] = b
            m += 1
    return keep[:m]


@njit(cache=True)
def _cast(boxes, x, y, theta, width, height, focal, eye_z, occ_z0, occ_z1, label_cols,
          id_cols, depth_cols, want_depth):
    """The ray caster: one view, column by column, into ``label_cols`` (W, H) uint8,
    ``id_cols`` (W, H) int32 and, when ``want_depth``, ``depth_cols`` (W, H) float32 (see
    ``render_view``)."""
    c, s = np.cos(theta), np.sin(theta)
    vis = _view_boxes(boxes, x, y, c, s, (width / 2) / focal)
    n = vis.shape[0]
    # nearest first: a column stops testing boxes once the next one's nearest point lies
    # beyond the occluder it already met (a ray enters a box no nearer than that point)
    near = np.empty(n)
    for j in range(n):
        ex = max(boxes[vis[j], 0] - x, 0.0, x - boxes[vis[j], 3])
        ey = max(boxes[vis[j], 1] - y, 0.0, y - boxes[vis[j], 4])
        near[j] = np.sqrt(ex * ex + ey * ey)
    order = np.argsort(near)
    vis = vis[order]
    near = near[order]
    bx0 = np.empty(n)
    by0 = np.empty(n)
    bx1 = np.empty(n)
    by1 = np.empty(n)
    for j in range(n):
        bx0[j] = boxes[vis[j], 0] - x
        by0[j] = boxes[vis[j], 1] - y
        bx1[j] = boxes[vis[j], 3] - x
        by1[j] = boxes[vis[j], 4] - y
    t_in = np.empty(n)
    t_out = np.empty(n)
    zlo = np.empty(n)
    zhi = np.empty(n)
    lab_of = np.empty(n, np.uint8)
    id_of = np.empty(n, np.int32)
    zbuf = np.empty(height)
    inv_slope = np.empty(height)
    centre = height / 2 - 0.5          # row whose centre would look straight ahead
    inv_row = np.empty(height)         # 1 / (centre - v): never 0, centre is a half row
    for v in range(height):
        inv_row[v] = 1.0 / (centre - v)
    for u in range(width):
        lat = width / 2 - (u + 0.5)
        dx = focal * c - lat * s
        dy = focal * s + lat * c
        h = np.sqrt(dx * dx + dy * dy)
        dx /= h
        dy /= h
        ix = 1.0 / dx if dx != 0.0 else np.inf
        iy = 1.0 / dy if dy != 0.0 else np.inf
        m = 0
        nearest_occ = np.inf
        for j in range(n):
            if near[j] > nearest_occ:
                break
            if dx != 0.0:
                ta = bx0[j] * ix
                tb = bx1[j] * ix
                lo, hi = min(ta, tb), max(ta, tb)
            elif bx0[j] > 0 or bx1[j] < 0:
                continue
            else:
                lo, hi = -np.inf, np.inf
            if dy != 0.0:
                ta = by0[j] * iy
                tb = by1[j] * iy
                lo, hi = max(lo, min(ta, tb)), min(hi, max(ta, tb))
            elif by0[j] > 0 or by1[j] < 0:
                continue
            lo = max(lo, 0.0)
            if hi < lo or lo > nearest_occ:
                continue
            b = vis[j]
            if boxes[b, 2] <= occ_z0 and boxes[b, 5] >= occ_z1:
                nearest_occ = lo
            # insertion into the list sorted by entry distance
            k = m
            while k > 0 and t_in[k - 1] > lo:
                t_in[k] = t_in[k - 1]
                t_out[k] = t_out[k - 1]
                zlo[k] = zlo[k - 1]
                zhi[k] = zhi[k - 1]
                lab_of[k] = lab_of[k - 1]
                id_of[k] = id_of[k - 1]
                k -= 1
            t_in[k] = lo
            t_out[k] = hi
            zlo[k] = boxes[b, 2] - eye_z
            zhi[k] = boxes[b, 5] - eye_z
            lab_of[k] = np.uint8(boxes[b, 6])
            id_of[k] = b
            m += 1
        while m > 0 and t_in[m - 1] > nearest_occ:
            m -= 1
        # paint boxes front to back over the rows each can cover; depth test per row
        colour, hit = label_cols[u], id_cols[u]
        for v in range(height):
            zbuf[v] = np.inf
            colour[v] = 255
            hit[v] = -1
            inv_slope[v] = h * inv_row[v]
        for k in range(m):
            a, b_out, lo_z, hi_z = t_in[k], t_out[k], zlo[k], zhi[k]
            s_max = (hi_z / a if a > 0 else 1e9) if hi_z > 0 else hi_z / b_out
            s_min = (lo_z / a if a > 0 else -1e9) if lo_z < 0 else lo_z / b_out
            v0 = max(0, int(np.floor(centre - min(s_max, 1e9) * h)) - 1)
            v1 = min(height - 1, int(np.ceil(centre - max(s_min, -1e9) * h)) + 1)
            lab, box = lab_of[k], id_of[k]
            mid = min(max(int(centre) + 1, v0), v1 + 1)   # rows < mid look up
            for v in range(np.uint64(v0), np.uint64(mid)):      # unsigned: no wraparound
                enter = max(a, lo_z * inv_slope[v])
                if enter <= min(b_out, hi_z * inv_slope[v]) and enter < zbuf[v]:
                    zbuf[v] = enter
                    colour[v] = lab
                    hit[v] = box
            for v in range(np.uint64(mid), np.uint64(v1 + 1)):
                enter = max(a, hi_z * inv_slope[v])
                if enter <= min(b_out, lo_z * inv_slope[v]) and enter < zbuf[v]:
                    zbuf[v] = enter
                    colour[v] = lab
                    hit[v] = box
        if want_depth:
            for v in range(height):
                slope = (centre - v) / h
                depth_cols[u, v] = zbuf[v] * np.sqrt(1.0 + slope * slope)


@njit(cache=True)
def _rows(cols, out):
    """out[v, u] = cols[u, v]: a view's rows from its columns, eight columns at a time."""
    width, height = cols.shape
    for u0 in range(0, width, 8):
        u1 = min(u0 + 8, width)
        if u1 - u0 == 8:
            for v in range(height):
                for k in range(8):
                    out[v, u0 + k] = cols[u0 + k, v]
        else:
            for v in range(height):
                for u in range(u0, u1):
                    out[v, u] = cols[u, v]


@njit(cache=True)
def render_view(boxes, x, y, theta, width, height, focal, eye_z, occ_z0, occ_z1,
                labels, ids, depth, want_depth):
    """Render one view into ``labels`` (H, W) uint8, ``ids`` (H, W) int32 (index of the box
    seen, -1 for none) and, when ``want_depth``, ``depth`` (H, W) float32 (metres along the
    ray). A box reaching from <= occ_z0 to >= occ_z1 hides
    everything behind it. Pixels no box covers get label 255 (a workspace that is not
    closed)."""
    label_cols = np.empty((width, height), np.uint8)
    id_cols = np.empty((width, height), np.int32)
    depth_cols = np.empty((width if want_depth else 0, height), np.float32)
    _cast(boxes, x, y, theta, width, height, focal, eye_z, occ_z0, occ_z1, label_cols,
          id_cols, depth_cols, want_depth)
    _rows(label_cols, labels)
    _rows(id_cols, ids)
    if want_depth:
        _rows(depth_cols, depth)


@njit(cache=True)
def render_labels(boxes, x, y, theta, width, height, focal, eye_z, occ_z0, occ_z1, labels,
                  id_cols):
    """``render_view`` without depth, the box ids left by column: ``labels`` (H, W) uint8 and
    ``id_cols`` (W, H) int32, the ids transposed (the noise reads a few of them; turning them
    around would cost more than the rest of the output)."""
    label_cols = np.empty((width, height), np.uint8)
    _cast(boxes, x, y, theta, width, height, focal, eye_z, occ_z0, occ_z1, label_cols,
          id_cols, np.empty((0, 0), np.float32), False)
    _rows(label_cols, labels)


@njit(parallel=True, cache=True)
def render_views(boxes, poses, width, height, focal, eye_z, occ_z0, occ_z1, labels, id_cols):
    """``render_labels`` of many views in parallel: labels (n, H, W) uint8, box ids by column
    (n, W, H) int32."""
    for i in prange(poses.shape[0]):
        render_labels(boxes, poses[i, 0], poses[i, 1], poses[i, 2], width, height, focal,
                      eye_z, occ_z0, occ_z1, labels[i], id_cols[i])


def colorize(labels):
    """Label image (H, W) -> RGB (H, W, 3) uint8 with LABEL_COLORS."""
    return LABEL_COLORS[labels]


def shade(labels, depth):
    """RGB for people: label colour darkened with distance (1 / (1 + 0.12 d), d in metres)."""
    rgb = LABEL_COLORS[labels].astype(np.float32)
    k = 1.0 / (1.0 + 0.12 * np.minimum(depth, 50.0))
    return (rgb * k[..., None]).astype(np.uint8)
