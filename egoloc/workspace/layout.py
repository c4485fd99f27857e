"""Procedural apartments made of labelled axis-aligned boxes.

An apartment is a rectangle of ``nx x ny`` grid cells (2 m each by default) with a bare
corridor along its long axis and a strip of rooms on each side: a living room, a kitchen, a
bathroom, bedrooms, and in bigger flats a study and a dining room. Every room opens onto the
corridor through a doorway of varied width with a frame and an open door leaf; walls have
real thickness (0.2 m outside, 0.1 m inside).

Rooms are furnished by plausible rules, each item drawn with its own probability and size, so
that no two rooms of a kind are alike: beds (with a headboard) against walls, nightstands
beside them, desks with a chair and often a screen, tables with chairs around them, sofas
facing a TV with a coffee table between, wardrobes, dressers, shelves, counters with upper
cabinets, plants and lamps; small things stand on tables and counters; windows of varied size
carry radiators and curtains; every room has a ceiling lamp and most have pictures and a rug.

Boxes are rows ``(x0, y0, z0, x1, y1, z1, label)`` in metres, label ids from ``egoloc.LABELS``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from egoloc.labels import LABEL_ID

WALL, FLOOR, CEIL = LABEL_ID["wall"], LABEL_ID["floor"], LABEL_ID["ceiling"]
BED, DOOR, TABLE, SOFA = LABEL_ID["bed"], LABEL_ID["door"], LABEL_ID["table"], LABEL_ID["sofa"]
FRIDGE, TV, OTHER = LABEL_ID["refrigerator"], LABEL_ID["tv"], LABEL_ID["other"]

CEILING_Z = 2.5      # m, underside of the ceiling
EXT_WALL = 0.2       # m, exterior wall thickness
INT_WALL = 0.1       # m, interior wall thickness
DOOR_W = 0.9         # m, doorway width
DOOR_H = 2.0         # m, doorway height (frame top above)
GAP = 0.01           # m, clearance between furniture and walls (avoids coplanar faces)


@dataclass
class Room:
    """A room: its kind and interior rectangle (x0, y0, x1, y1) in metres."""
    kind: str
    rect: tuple
    doors: list = field(default_factory=list)   # clearance rectangles kept free of furniture


class _Builder:
    """Accumulates boxes and the furniture footprints used for overlap checks."""

    def __init__(self, rng):
        self.rng = rng
        self.boxes = []
        self.furniture = []          # indices into boxes of removable furniture

    def add(self, x0, y0, z0, x1, y1, z1, label, furniture=False):
        self.boxes.append((min(x0, x1), min(y0, y1), z0, max(x0, x1), max(y0, y1), z1, label))
        if furniture:
            self.furniture.append(len(self.boxes) - 1)
        return len(self.boxes) - 1

    def blocked(self, rect, room, tall_only=False, margin=0.05):
        """True when ``rect`` overlaps a door zone or placed furniture (inflated by margin;
        only furniture over 1.2 m tall with ``tall_only``, for things hung on walls)."""
        x0, y0, x1, y1 = rect
        for i in self.furniture:
            b = self.boxes[i]
            if tall_only and b[5] < 1.2:
                continue
            if x0 < b[3] + margin and b[0] - margin < x1 and y0 < b[4] + margin and b[1] - margin < y1:
                return True
        for d in room.doors:      # nothing in a doorway, not even a picture on its lintel
            if x0 < d[2] and d[0] < x1 and y0 < d[3] and d[1] < y1:
                return True
        return False


def _wall_rect(room, side, along0, length, depth):
    """Rectangle of ``length`` x ``depth`` against ``side`` of a room, ``along0`` from its start."""
    x0, y0, x1, y1 = room.rect
    if side == "S":
        return (x0 + along0, y0 + GAP, x0 + along0 + length, y0 + GAP + depth)
    if side == "N":
        return (x0 + along0, y1 - GAP - depth, x0 + along0 + length, y1 - GAP)
    if side == "W":
        return (x0 + GAP, y0 + along0, x0 + GAP + depth, y0 + along0 + length)
    return (x1 - GAP - depth, y0 + along0, x1 - GAP, y0 + along0 + length)


def _side_length(room, side):
    x0, y0, x1, y1 = room.rect
    return (x1 - x0) if side in "SN" else (y1 - y0)


OPPOSITE = {"S": "N", "N": "S", "W": "E", "E": "W"}


def _against_wall(b, room, side, length, depth, z0, z1, label, tries=12, along=None,
                  tall_only=False):
    """Place a box against a wall of the room; returns its rectangle or None."""
    span = _side_length(room, side) - length - 2 * GAP
    if span < 0:
        return None
    for _ in range(tries if along is None else 1):
        a = GAP + (b.rng.uniform(0, span) if along is None else min(max(along, 0), span))
        rect = _wall_rect(room, side, a, length, depth)
        if not b.blocked(rect, room, tall_only=tall_only):
            b.add(rect[0], rect[1], z0, rect[2], rect[3], z1, label, furniture=True)
            return rect
    return None


def _free_standing(b, room, w, d, z1, label, center=None, tries=12):
    """Place a free-standing box (e.g. a table) inside the room, 0.6 m from its walls."""
    x0, y0, x1, y1 = room.rect
    for _ in range(tries):
        if center is None:
            if x1 - x0 - w < 1.2 or y1 - y0 - d < 1.2:
                return None
            cx = b.rng.uniform(x0 + 0.6 + w / 2, x1 - 0.6 - w / 2)
            cy = b.rng.uniform(y0 + 0.6 + d / 2, y1 - 0.6 - d / 2)
        else:
            cx, cy = center
        rect = (cx - w / 2, cy - d / 2, cx + w / 2, cy + d / 2)
        if not b.blocked(rect, room):
            b.add(rect[0], rect[1], 0.0, rect[2], rect[3], z1, label, furniture=True)
            return rect
        if center is not None:
            return None
    return None


def _wall_decor(b, room, sides, width, z0, z1, label, depth=0.03):
    """A thin item on a wall (window, picture, closet door) clear of tall furniture."""
    for side in b.rng.permutation(list(sides)):
        if _against_wall(b, room, side, width, depth, z0, z1, label, tries=6,
                         tall_only=True) is not None:
            return True
    return False


SIDES = ("S", "N", "W", "E")
NORMAL = {"S": (0, 1), "N": (0, -1), "W": (1, 0), "E": (-1, 0)}   # into the room


def _along(room, side, rect):
    """Offset (m) of ``rect`` along ``side`` from the side's start."""
    return rect[0] - room.rect[0] if side in "SN" else rect[1] - room.rect[1]


def _on_some_wall(b, room, length, depth, z0, z1, label, sides=SIDES, tall_only=False):
    """Place a box against the first of the shuffled ``sides`` with room for it;
    (rect, side) or (None, None)."""
    for side in b.rng.permutation(list(sides)):
        rect = _against_wall(b, room, side, length, depth, z0, z1, label, tall_only=tall_only)
        if rect is not None:
            return rect, side
    return None, None


def _uniform(b, lo, hi):
    return float(b.rng.uniform(lo, hi))


def _items_on(b, rect, z, n_max):
    """Up to ``n_max`` small things (books, vases, lamps, a microwave) standing on a surface
    at height ``z``; they do not block the robot (they stand on furniture)."""
    x0, y0, x1, y1 = rect
    for _ in range(int(b.rng.integers(0, n_max + 1))):
        w, d = min(_uniform(b, 0.1, 0.45), x1 - x0), min(_uniform(b, 0.1, 0.4), y1 - y0)
        ix, iy = _uniform(b, x0, x1 - w), _uniform(b, y0, y1 - d)
        b.add(ix, iy, z, ix + w, iy + d, z + _uniform(b, 0.08, 0.45), OTHER)


def _chairs(b, room, table, n):
    """Up to ``n`` chairs around a table: along its long sides, then at its ends."""
    x0, y0, x1, y1 = table
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    long_x = x1 - x0 >= y1 - y0
    spots = []
    for off in (-0.3, 0.3) if n > 2 else (0.0,):
        if long_x:
            spots += [(cx + off * (x1 - x0), y0 - 0.3), (cx + off * (x1 - x0), y1 + 0.3)]
        else:
            spots += [(x0 - 0.3, cy + off * (y1 - y0)), (x1 + 0.3, cy + off * (y1 - y0))]
    spots += [(x0 - 0.3, cy), (x1 + 0.3, cy)] if long_x else [(cx, y0 - 0.3), (cx, y1 + 0.3)]
    for spot in spots[:n]:
        _free_standing(b, room, 0.42, 0.42, _uniform(b, 0.8, 1.0), OTHER, center=spot)


def _facing(b, room, side, rect, gap, w, d, z1, label):
    """A free-standing box ``gap`` m out from a wall-standing ``rect`` (a chair at a desk,
    a coffee table before a sofa)."""
    nx, ny = NORMAL[side]
    cx, cy = (rect[0] + rect[2]) / 2, (rect[1] + rect[3]) / 2
    w, d = (w, d) if side in "SN" else (d, w)
    return _free_standing(b, room, w, d, z1, label, center=(cx + nx * gap, cy + ny * gap))


def _windows(b, room, ext_sides):
    """A window of varied size on each outside wall, often with a radiator below and
    curtains beside it."""
    for side in ext_sides:
        w = _uniform(b, 0.7, 2.2)
        sill = _uniform(b, 0.5, 1.1)
        rect = _against_wall(b, room, side, w, 0.03, sill, min(sill + _uniform(b, 0.9, 1.5),
                                                               2.3), OTHER, tall_only=True)
        if rect is None:
            continue
        a = _along(room, side, rect)
        if b.rng.random() < 0.6 and sill > 0.75:                 # radiator under it
            _against_wall(b, room, side, min(w, 1.2), 0.1, 0.15, sill - 0.1, OTHER,
                          along=a + (w - min(w, 1.2)) / 2)
        if b.rng.random() < 0.4:                                 # curtains
            for ca in (a - 0.25, a + w + 0.05):
                _against_wall(b, room, side, 0.2, 0.08, 0.1, 2.4, OTHER, along=ca,
                              tall_only=True)


def _desk(b, room, monitor_p):
    desk, side = _on_some_wall(b, room, _uniform(b, 1.0, 1.6), _uniform(b, 0.55, 0.75),
                               0.0, 0.75, TABLE)
    if desk is None:
        return
    _facing(b, room, side, desk, 0.65, 0.45, 0.45, _uniform(b, 0.85, 1.1), OTHER)   # chair
    if b.rng.random() < monitor_p:                   # a screen on the desk
        m = _wall_rect(room, side, _along(room, side, desk) + 0.2, 0.6, 0.1)
        b.add(m[0], m[1], 0.8, m[2], m[3], 1.2, TV)
    _items_on(b, desk, 0.75, 3)


def _shelves(b, room, n, depth=0.35):
    for _ in range(n):
        _on_some_wall(b, room, _uniform(b, 0.6, 1.4), depth, 0.0, _uniform(b, 0.9, 2.1), OTHER)


def _bedroom(b, room, ext_sides):
    bw = float(b.rng.choice([0.9, 1.2, 1.4, 1.6, 1.8]))
    bed, side = _on_some_wall(b, room, bw, _uniform(b, 1.9, 2.1), 0.0, _uniform(b, 0.45, 0.65),
                              BED)
    if bed is not None:
        a = _along(room, side, bed)
        head = _wall_rect(room, side, a, bw, 0.06)                # headboard
        b.add(head[0], head[1], 0.0, head[2], head[3], _uniform(b, 0.8, 1.3), BED)
        for off in (-0.5, bw + 0.05)[:int(b.rng.integers(0, 3))]:
            stand = _against_wall(b, room, side, 0.45, 0.4, 0.0, 0.55, OTHER, along=a + off)
            if stand is not None and b.rng.random() < 0.7:
                _items_on(b, stand, 0.55, 1)                      # bedside lamp
        if b.rng.random() < 0.6:
            _wall_decor(b, room, side, _uniform(b, 0.5, 1.2), 1.3, 1.8, OTHER)   # picture
    if b.rng.random() < 0.85:
        _on_some_wall(b, room, _uniform(b, 0.9, 2.0), 0.6, 0.0, _uniform(b, 1.8, 2.3), OTHER)
    if b.rng.random() < 0.5:                                      # dresser with a mirror
        dresser, dside = _on_some_wall(b, room, _uniform(b, 0.8, 1.4), 0.45, 0.0, 0.85, OTHER)
        if dresser is not None:
            _items_on(b, dresser, 0.85, 2)
            if b.rng.random() < 0.3:
                tv = _wall_rect(room, dside, _along(room, dside, dresser) + 0.1, 0.7, 0.08)
                b.add(tv[0], tv[1], 0.9, tv[2], tv[3], 1.35, TV)
            else:
                _wall_decor(b, room, dside, 0.6, 1.1, 1.8, OTHER)
    if b.rng.random() < 0.45:
        _desk(b, room, 0.3)
    if b.rng.random() < 0.3:
        _on_some_wall(b, room, 0.8, 0.8, 0.0, 0.85, SOFA)        # armchair
    _shelves(b, room, int(b.rng.random() < 0.4))
    if b.rng.random() < 0.6:
        _wall_decor(b, room, SIDES, _uniform(b, 0.7, 0.9), 0.0, DOOR_H, DOOR)  # closet door
    _windows(b, room, ext_sides)


def _living(b, room, ext_sides):
    long_sides = ["S", "N"] if _side_length(room, "S") >= _side_length(room, "W") else ["W", "E"]
    sofa, side = _on_some_wall(b, room, _uniform(b, 1.6, 2.6), 0.9, 0.0, _uniform(b, 0.75, 0.95),
                               SOFA, sides=long_sides)
    if sofa is None:
        sofa, side = _on_some_wall(b, room, 1.6, 0.9, 0.0, 0.85, SOFA)
    if sofa is not None:
        opp = OPPOSITE[side]
        a = _along(room, side, sofa) + 0.3
        stand = (_against_wall(b, room, opp, 1.4, 0.45, 0.0, 0.5, OTHER, along=a)
                 or _against_wall(b, room, opp, 1.4, 0.45, 0.0, 0.5, OTHER))
        if stand is not None:
            tw = _uniform(b, 0.9, 1.5)
            tv = _wall_rect(room, opp, _along(room, opp, stand) + (1.4 - tw) / 2, tw, 0.08)
            b.add(tv[0], tv[1], 0.6, tv[2], tv[3], 0.6 + tw * 0.58, TV)
        coffee = _facing(b, room, side, sofa, 1.05, _uniform(b, 0.8, 1.3), 0.6, 0.45, TABLE)
        if coffee is not None:
            _items_on(b, coffee, 0.45, 2)
    for _ in range(int(b.rng.integers(0, 3))):
        _on_some_wall(b, room, 0.85, 0.85, 0.0, 0.9, SOFA)       # armchairs
    _shelves(b, room, int(b.rng.integers(1, 3)))
    side_table, _ = _on_some_wall(b, room, 0.5, 0.5, 0.0, 0.6, TABLE)
    if side_table is not None:
        _items_on(b, side_table, 0.6, 1)
    if b.rng.random() < 0.5:                                      # dining corner
        table = _free_standing(b, room, _uniform(b, 1.2, 1.8), _uniform(b, 0.8, 1.0), 0.75, TABLE)
        if table is not None:
            _chairs(b, room, table, int(b.rng.integers(2, 7)))
    if b.rng.random() < 0.5:
        sideboard, _ = _on_some_wall(b, room, _uniform(b, 1.2, 2.0), 0.45, 0.0, 0.9, OTHER)
        if sideboard is not None:
            _items_on(b, sideboard, 0.9, 3)
    _wall_decor(b, room, SIDES, _uniform(b, 0.8, 1.6), 1.2, 1.9, OTHER)       # picture
    _windows(b, room, ext_sides)


def _kitchen(b, room, ext_sides):
    fridge = None
    counter, side = _on_some_wall(b, room, min(_side_length(room, "S") - 1.0,
                                               _uniform(b, 1.8, 3.0)), 0.6, 0.0, 0.9, OTHER)
    if counter is not None:
        a = _along(room, side, counter)
        length = counter[2] - counter[0] if side in "SN" else counter[3] - counter[1]
        if b.rng.random() < 0.8:                                  # upper cabinets
            upper = _wall_rect(room, side, a, length, 0.35)
            b.add(upper[0], upper[1], 1.5, upper[2], upper[3], _uniform(b, 2.1, 2.3), OTHER)
        else:                                                     # a hood over the stove
            hood = _wall_rect(room, side, a + length / 2 - 0.3, 0.6, 0.5)
            b.add(hood[0], hood[1], 1.6, hood[2], hood[3], 2.2, OTHER)
        _items_on(b, counter, 0.9, 4)
        for along in (a + length + 0.05, a - 0.75)[::int(b.rng.choice([1, -1]))]:
            if 0 <= along <= _side_length(room, side) - 0.7:     # refrigerator beside it
                fridge = fridge or _against_wall(b, room, side, 0.7, 0.7, 0.0,
                                                 _uniform(b, 1.7, 2.0), FRIDGE, along=along)
    if fridge is None:
        fridge, _ = _on_some_wall(b, room, 0.7, 0.7, 0.0, 1.8, FRIDGE)
    if b.rng.random() < 0.5:                                      # second counter run
        extra, _ = _on_some_wall(b, room, _uniform(b, 1.0, 1.8), 0.6, 0.0, 0.9, OTHER)
        if extra is not None:
            _items_on(b, extra, 0.9, 2)
    table = _free_standing(b, room, _uniform(b, 0.9, 1.5), _uniform(b, 0.7, 0.9), 0.75, TABLE)
    if table is not None:
        _chairs(b, room, table, int(b.rng.integers(1, 5)))
        _items_on(b, table, 0.75, 2)
    _shelves(b, room, int(b.rng.random() < 0.4), depth=0.3)
    _windows(b, room, ext_sides)


def _bathroom(b, room, ext_sides):
    if b.rng.random() < 0.6:
        _on_some_wall(b, room, _uniform(b, 1.5, 1.8), 0.7, 0.0, 0.55, OTHER)   # bathtub
    else:
        _on_some_wall(b, room, 0.9, 0.9, 0.0, 2.0, OTHER)                       # shower
    sink, side = _on_some_wall(b, room, _uniform(b, 0.5, 1.0), 0.45, 0.0, 0.85, OTHER)
    if sink is not None:
        _wall_decor(b, room, side, _uniform(b, 0.4, 0.9), 1.1, 1.8, OTHER)     # mirror
    _on_some_wall(b, room, 0.4, 0.6, 0.0, 0.4, OTHER)                           # toilet
    if b.rng.random() < 0.5:
        _on_some_wall(b, room, 0.6, 0.6, 0.0, 0.85, OTHER)                      # washer
    if b.rng.random() < 0.5:
        _on_some_wall(b, room, 0.5, 0.08, 0.3, 1.2, OTHER)                      # towel rail
    _windows(b, room, ext_sides)


def _study(b, room, ext_sides):
    _desk(b, room, 0.8)
    _shelves(b, room, int(b.rng.integers(1, 4)))
    if b.rng.random() < 0.4:
        _on_some_wall(b, room, _uniform(b, 1.4, 2.0), 0.85, 0.0, 0.85, SOFA)  # sofa bed
    if b.rng.random() < 0.5:
        _on_some_wall(b, room, 0.45, 0.6, 0.0, _uniform(b, 0.7, 1.3), OTHER)  # filing cabinet
    _windows(b, room, ext_sides)


def _dining(b, room, ext_sides):
    table = _free_standing(b, room, _uniform(b, 1.4, 2.2), _uniform(b, 0.8, 1.1), 0.75, TABLE)
    if table is not None:
        _chairs(b, room, table, int(b.rng.integers(4, 7)))
        _items_on(b, table, 0.75, 3)
    sideboard, _ = _on_some_wall(b, room, _uniform(b, 1.2, 2.0), 0.45, 0.0, 0.9, OTHER)
    if sideboard is not None:
        _items_on(b, sideboard, 0.9, 3)
    _shelves(b, room, int(b.rng.integers(0, 2)), depth=0.45)      # glass cabinet
    _windows(b, room, ext_sides)


def _corridor(b, room):
    for _ in range(int(b.rng.integers(1, 3))):
        _wall_decor(b, room, ["S", "N"], _uniform(b, 0.4, 0.9), 1.3, 1.8, OTHER)   # pictures
    if b.rng.random() < 0.7:                                      # shoe cabinet
        _against_wall(b, room, b.rng.choice(["S", "N"]), _uniform(b, 0.6, 1.2), 0.35, 0.0,
                      _uniform(b, 0.8, 1.2), OTHER)
    if b.rng.random() < 0.5:                                      # mirror
        _wall_decor(b, room, ["S", "N"], 0.5, 0.6, 1.9, OTHER)
    if b.rng.random() < 0.5:                                      # coat rack
        _against_wall(b, room, b.rng.choice(["S", "N"]), 0.4, 0.3, 0.0, 1.8, OTHER)


def _clutter(b, room, ext_sides):
    """What every lived-in room has: a ceiling lamp, pictures, a floor lamp or plant, and a
    rug in living rooms and bedrooms."""
    x0, y0, x1, y1 = room.rect
    cx = b.rng.uniform(x0 + 0.4 * (x1 - x0), x0 + 0.6 * (x1 - x0))
    cy = b.rng.uniform(y0 + 0.4 * (y1 - y0), y0 + 0.6 * (y1 - y0))
    r = _uniform(b, 0.12, 0.35) if room.kind != "corridor" else 0.15
    drop = _uniform(b, 0.1, 0.6) if room.kind != "corridor" else 0.15   # pendant or flush
    b.add(cx - r, cy - r, CEILING_Z - drop, cx + r, cy + r, CEILING_Z, OTHER)  # ceiling lamp
    for _ in range(int(b.rng.integers(1, 5))):                                   # pictures
        w, z0 = b.rng.uniform(0.3, 1.2), b.rng.uniform(1.1, 1.5)
        _wall_decor(b, room, SIDES, w, z0, z0 + b.rng.uniform(0.3, 0.8), OTHER)
    if b.rng.random() < 0.4:                                                    # wall lamp
        z0 = _uniform(b, 1.6, 1.9)
        _wall_decor(b, room, SIDES, 0.2, z0, z0 + 0.25, OTHER, depth=0.12)
    if room.kind != "corridor":
        if b.rng.random() < 0.5:                                                # wall shelf
            shelf, _ = _on_some_wall(b, room, _uniform(b, 0.6, 1.2), 0.25, 1.3, 1.35, OTHER,
                                     tall_only=True)
            if shelf is not None:
                _items_on(b, shelf, 1.35, 3)
        for _ in range(int(b.rng.integers(1, 3))):                               # lamp / plant
            size = _uniform(b, 0.3, 0.5)
            _on_some_wall(b, room, size, size, 0.0, _uniform(b, 0.6, 1.7), OTHER)
        for _ in range(int(b.rng.integers(0, 3))):                               # boxes, baskets
            _on_some_wall(b, room, _uniform(b, 0.3, 0.6), _uniform(b, 0.3, 0.5), 0.0,
                          _uniform(b, 0.2, 0.5), OTHER)
    if room.kind in ("living", "bedroom", "study", "dining") and x1 - x0 > 2.6 and y1 - y0 > 2.6:
        w = min(b.rng.uniform(1.2, 2.2), x1 - x0 - 0.65)                        # rug (flat)
        d = min(b.rng.uniform(1.0, 1.8), y1 - y0 - 0.65)
        rx, ry = b.rng.uniform(x0 + 0.3, x1 - 0.3 - w), b.rng.uniform(y0 + 0.3, y1 - 0.3 - d)
        b.add(rx, ry, 0.0, rx + w, ry + d, 0.01, OTHER)


FURNISH = {"bedroom": _bedroom, "living": _living, "kitchen": _kitchen, "bathroom": _bathroom,
           "study": _study, "dining": _dining}


def _split_strip(rng, length, kinds):
    """Widths (m) of rooms along a strip of ``length`` m, one per kind, randomised around
    each kind's preferred size and scaled to fill the strip exactly."""
    pref = {"living": 5.5, "kitchen": 3.6, "bedroom": 3.4, "bathroom": 2.4, "study": 3.0,
            "dining": 3.6}
    w = np.array([pref[k] * rng.uniform(0.85, 1.15) for k in kinds])
    w *= length / w.sum()
    return np.round(w, 2)


def _plan_rooms(rng, length):
    """Room kinds of the two strips along a corridor of ``length`` m: the living room and
    the kitchen on one side, a bathroom and bedrooms (and a study in big flats) on both."""
    n_a = max(2, int(round(length / 4.4)))
    n_b = max(2, int(round(length / 3.4)))
    extra = ["bedroom", "dining", "study", "bedroom", "bathroom", "bedroom"]
    side_a = ["living", "kitchen"] + [extra[i % len(extra)] for i in range(n_a - 2)]
    side_b = ["bathroom"] + ["bedroom"] * (n_b - 1)
    rng.shuffle(side_a)
    rng.shuffle(side_b)
    return side_a, side_b


def build_apartment(nx, ny, seed, cell_m=2.0):
    """Boxes ``(n, 7)`` and rooms of an apartment of ``nx`` x ``ny`` grid cells."""
    rng = np.random.default_rng(seed)
    transpose = ny > nx
    if transpose:
        nx, ny = ny, nx
    W, D = nx * cell_m, ny * cell_m
    b = _Builder(rng)
    b.add(0, 0, -0.1, W, D, 0.0, FLOOR)
    b.add(0, 0, CEILING_Z, W, D, CEILING_Z + 0.1, CEIL)
    for r in ((0, 0, W, EXT_WALL), (0, D - EXT_WALL, W, D), (0, 0, EXT_WALL, D),
              (W - EXT_WALL, 0, W, D)):
        b.add(r[0], r[1], 0.0, r[2], r[3], CEILING_Z, WALL)

    inner = D - 2 * EXT_WALL
    cw = round(float(rng.uniform(1.2, 1.6)), 1)
    south_depth = round(float((inner - cw - 2 * INT_WALL) * rng.uniform(0.45, 0.58)), 2)
    yc0 = EXT_WALL + south_depth + INT_WALL          # corridor south face
    yc1 = yc0 + cw                                   # corridor north face
    corridor = Room("corridor", (EXT_WALL, yc0, W - EXT_WALL, yc1))
    south_kinds, north_kinds = _plan_rooms(rng, W - 2 * EXT_WALL)
    if rng.random() < 0.5:
        south_kinds, north_kinds = north_kinds, south_kinds
    rooms = [corridor]
    gaps = {"S": [], "N": []}     # doorway x-intervals in the corridor's south / north wall
    for strip, kinds in (("S", south_kinds), ("N", north_kinds)):
        ys = (EXT_WALL, yc0 - INT_WALL) if strip == "S" else (yc1 + INT_WALL, D - EXT_WALL)
        widths = _split_strip(rng, W - 2 * EXT_WALL + INT_WALL, kinds)
        x = EXT_WALL
        for i, (kind, w) in enumerate(zip(kinds, widths)):
            x_end = W - EXT_WALL if i == len(kinds) - 1 else x + w - INT_WALL
            room = Room(kind, (x, ys[0], x_end, ys[1]))
            if i < len(kinds) - 1:
                b.add(x_end, ys[0], 0.0, x_end + INT_WALL, ys[1], CEILING_Z, WALL)
            opening = round(float(rng.uniform(*((1.2, 1.8) if kind == "living" else
                                                  (DOOR_W - 0.1, DOOR_W + 0.1)))), 2)
            gx = x + 0.3 + rng.uniform(0, max(x_end - x - opening - 0.6, 0))
            gaps[strip].append((gx, gx + opening, kind != "living"))
            face = ys[1] if strip == "S" else ys[0]
            inward = -1 if strip == "S" else 1
            # keep a 1.1 m deep zone inside the room in front of the doorway free
            room.doors.append((gx - 0.1, min(face, face + inward * 1.1),
                               gx + opening + 0.1, max(face, face + inward * 1.1)))
            # and on the corridor side: nothing hung or stood in the doorway
            side = yc0 if strip == "S" else yc1
            corridor.doors.append((gx - 0.1, side - 0.6, gx + opening + 0.1, side + 0.6))
            rooms.append(room)
            x = x_end + INT_WALL
    for strip, (wy0, wy1) in (("S", (yc0 - INT_WALL, yc0)), ("N", (yc1, yc1 + INT_WALL))):
        x = EXT_WALL
        for gx0, gx1, has_leaf in sorted(gaps[strip]):
            b.add(x, wy0, 0.0, gx0, wy1, CEILING_Z, WALL)
            b.add(gx0, wy0, DOOR_H + 0.1, gx1, wy1, CEILING_Z, WALL)          # lintel
            b.add(gx0, wy0 - 0.02, DOOR_H, gx1, wy1 + 0.02, DOOR_H + 0.1, DOOR)  # frame top
            for jx in (gx0, gx1 - 0.05):                                        # jambs
                b.add(jx, wy0 - 0.02, 0.0, jx + 0.05, wy1 + 0.02, DOOR_H, DOOR)
            if has_leaf:                       # open leaf, perpendicular, inside the room
                hinge = gx0 + 0.05 if rng.random() < 0.5 else gx1 - 0.09
                if strip == "S":
                    b.add(hinge, wy0 - 0.02 - 0.8, 0.0, hinge + 0.04, wy0 - 0.02, DOOR_H, DOOR)
                else:
                    b.add(hinge, wy1 + 0.02, 0.0, hinge + 0.04, wy1 + 0.02 + 0.8, DOOR_H, DOOR)
            x = gx1
        b.add(x, wy0, 0.0, W - EXT_WALL, wy1, CEILING_Z, WALL)
    # entrance: a closed door on the exterior wall at one end of the corridor
    ex = EXT_WALL + GAP if rng.random() < 0.5 else W - EXT_WALL - GAP - 0.03
    ey = yc0 + (cw - DOOR_W) / 2
    b.add(ex, ey, 0.0, ex + 0.03, ey + DOOR_W, DOOR_H, DOOR)
    corridor.doors.append((ex - 0.9, ey - 0.1, ex + 0.9, ey + DOOR_W + 0.1))

    for room in rooms[1:]:
        ext_sides = [s for s, hit in (("S", room.rect[1] <= EXT_WALL + 1e-6),
                                      ("N", room.rect[3] >= D - EXT_WALL - 1e-6),
                                      ("W", room.rect[0] <= EXT_WALL + 1e-6),
                                      ("E", room.rect[2] >= W - EXT_WALL - 1e-6)) if hit]
        FURNISH[room.kind](b, room, ext_sides)
        _clutter(b, room, ext_sides)
    _corridor(b, corridor)
    _clutter(b, corridor, [])

    boxes = np.array(b.boxes, dtype=np.float64)
    furniture = np.array(b.furniture, dtype=np.int64)
    if transpose:
        boxes = boxes[:, [1, 0, 2, 4, 3, 5, 6]]
        for room in rooms:
            r = room.rect
            room.rect = (r[1], r[0], r[3], r[2])
    return boxes, rooms, furniture
