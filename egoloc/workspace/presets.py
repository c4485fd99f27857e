"""The five preset apartments standing in for the paper's HM3D scenes, and ``generate``."""
from __future__ import annotations

import functools
import os

import numpy as np

from egoloc.workspace.layout import build_apartment
from egoloc.workspace.world import Workspace

# name -> (cells along x, cells along y, layout seed). 12 heading bins per cell give the
# paper's class counts 576, 648, 720, 336, 576.
PRESETS = {
    "ws800": (8, 6, 800),
    "ws801": (9, 6, 801),
    "ws802": (10, 6, 802),
    "ws806": (7, 4, 806),
    "ws808": (4, 12, 808),
}


def generate(seed, nx=8, ny=6, cell_m=2.0, name=None):
    """A new random apartment of ``nx`` x ``ny`` cells of ``cell_m`` metres; same seed and
    size give identical geometry (built once per process: ``_layout``)."""
    if nx < 3 or ny < 3:
        raise ValueError(f"an apartment needs at least 3 x 3 cells, got {nx} x {ny}")
    boxes, rooms = _layout(int(seed), int(nx), int(ny), float(cell_m))
    return Workspace(boxes.copy(), name or f"gen{seed}", rooms)


@functools.lru_cache(maxsize=16)
def _layout(seed, nx, ny, cell_m):
    """(boxes (n, 7), copied by the caller, and rooms) of ``generate``'s apartment: the drawn
    layout, less the furniture that leaves a grid cell without free space or cuts off a free pocket.
    Kept per process: every job of a run loads its preset, and the pruning builds the
    workspace about ten times."""
    boxes, rooms, furniture = build_apartment(nx, ny, seed, cell_m)
    name = "pruning"
    keep = np.ones(len(boxes), bool)
    ws = Workspace(boxes, name, rooms)
    # drop furniture (largest first) from any grid cell left without free space
    for cx, cy in _dead_cells(ws, cell_m):
        cell = (cx * cell_m, cy * cell_m, (cx + 1) * cell_m, (cy + 1) * cell_m)
        hits = [i for i in furniture if keep[i] and boxes[i, 0] < cell[2] and
                cell[0] < boxes[i, 3] and boxes[i, 1] < cell[3] and cell[1] < boxes[i, 4]]
        for i in sorted(hits, key=lambda i: -_footprint(boxes[i])):
            keep[i] = False
            ws = Workspace(boxes[keep], name, rooms)
            if not _dead_cells(ws, cell_m, only=[(cx, cy)]):
                break
    # then, smallest first, furniture beside any sizeable free pocket it cuts off
    while (beside := _beside_pockets(ws, boxes, [i for i in furniture if keep[i]])):
        keep[min(beside, key=lambda i: _footprint(boxes[i]))] = False
        ws = Workspace(boxes[keep], name, rooms)
    return ws.boxes, tuple(ws.rooms)


def _footprint(box):
    return (box[3] - box[0]) * (box[4] - box[1])


def _beside_pockets(ws, boxes, candidates, min_cells=200):
    """Indices of ``candidates`` (rows of ``boxes``) touching a free pocket of ``min_cells``
    raster cells or more cut off from the main free region."""
    from scipy import ndimage
    lab, _ = ndimage.label(ws.free_map)
    sizes = np.bincount(lab.ravel())[1:]
    pockets = [k + 1 for k in np.nonzero(sizes >= min_cells)[0] if k != sizes.argmax()]
    if not pockets:
        return []
    near = ndimage.binary_dilation(np.isin(lab, pockets), iterations=6)
    res, (ox, oy) = ws.raster_res, ws.raster_origin
    out = []
    for i in candidates:
        c0, r0 = max(int((boxes[i, 0] - ox) / res), 0), max(int((boxes[i, 1] - oy) / res), 0)
        c1, r1 = int(np.ceil((boxes[i, 3] - ox) / res)), int(np.ceil((boxes[i, 4] - oy) / res))
        if near[r0:r1, c0:c1].any():
            out.append(i)
    return out


def _dead_cells(ws, cell_m, only=None):
    """Grid cells (ix, iy) with no free raster cell inside."""
    x0, y0, x1, y1 = ws.extent
    per = int(round(cell_m / ws.raster_res))
    nx, ny = int(round((x1 - x0) / cell_m)), int(round((y1 - y0) / cell_m))
    cells = only or [(i, j) for j in range(ny) for i in range(nx)]
    return [(i, j) for i, j in cells
            if not ws.free_map[j * per:(j + 1) * per, i * per:(i + 1) * per].any()]


def reference_boxes(sim_version, name):
    """Boxes of preset ``name`` as simulator ``sim_version`` built them (kept for side-by-side
    benchmarks in egoloc/workspace/reference/simN_presets.npz; only version 3 is kept)."""
    path = os.path.join(os.path.dirname(__file__), "reference", f"sim{sim_version}_presets.npz")
    if not os.path.exists(path):
        raise ValueError(f"no reference boxes of simulator version {sim_version}; kept: 3")
    with np.load(path) as f:
        if name not in f.files:
            raise ValueError(f"unknown workspace {name!r}; presets are {', '.join(f.files)}")
        return f[name]


def load(name):
    """One of the preset workspaces ``ws800 ws801 ws802 ws806 ws808``, or the recording in
    folder ``name`` (``frames.open_recording``)."""
    from egoloc.workspace import frames
    if name not in PRESETS:
        if frames.is_recording(name):
            return frames.open_recording(name)
        raise ValueError(f"unknown workspace {name!r}; presets are {', '.join(PRESETS)}, or "
                         f"give a recording's folder (docs/frames.md)")
    nx, ny, seed = PRESETS[name]
    return generate(seed, nx, ny, name=name)
