"""The five preset apartments standing in for the paper's HM3D scenes, and ``generate``."""
from __future__ import annotations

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
    size give identical geometry."""
    if nx < 3 or ny < 3:
        raise ValueError(f"an apartment needs at least 3 x 3 cells, got {nx} x {ny}")
    boxes, rooms, furniture = build_apartment(nx, ny, seed, cell_m)
    ws = Workspace(boxes, name or f"gen{seed}", rooms)
    # drop furniture (largest first) from any grid cell left without free space
    dead = _dead_cells(ws, cell_m)
    if dead:
        keep = np.ones(len(boxes), bool)
        for cx, cy in dead:
            cell = (cx * cell_m, cy * cell_m, (cx + 1) * cell_m, (cy + 1) * cell_m)
            hits = [i for i in furniture if keep[i] and boxes[i, 0] < cell[2] and
                    cell[0] < boxes[i, 3] and boxes[i, 1] < cell[3] and cell[1] < boxes[i, 4]]
            hits.sort(key=lambda i: -(boxes[i, 3] - boxes[i, 0]) * (boxes[i, 4] - boxes[i, 1]))
            for i in hits:
                keep[i] = False
                if not _dead_cells(Workspace(boxes[keep], ws.name, rooms), cell_m,
                                   only=[(cx, cy)]):
                    break
        ws = Workspace(boxes[keep], ws.name, rooms)
    return ws


def _dead_cells(ws, cell_m, only=None):
    """Grid cells (ix, iy) with no free raster cell inside."""
    x0, y0, x1, y1 = ws.extent
    per = int(round(cell_m / ws.raster_res))
    nx, ny = int(round((x1 - x0) / cell_m)), int(round((y1 - y0) / cell_m))
    cells = only or [(i, j) for j in range(ny) for i in range(nx)]
    return [(i, j) for i, j in cells
            if not ws.free_map[j * per:(j + 1) * per, i * per:(i + 1) * per].any()]


def load(name):
    """One of the preset workspaces ``ws800 ws801 ws802 ws806 ws808``."""
    if name not in PRESETS:
        raise ValueError(f"unknown workspace {name!r}; presets are {', '.join(PRESETS)}")
    nx, ny, seed = PRESETS[name]
    return generate(seed, nx, ny, name=name)
