"""Segmentation noise: clean label views -> what a PSPNet-like segmenter would output.

The paper parses the output of a PSPNet (ResNet-50, ADE20K: about 80 % pixel accuracy). A
real network's errors have a structure, and this model copies it; every effect is seeded and
scaled by ``level`` (0 = clean):

1. boundaries: most wrong pixels lie in a band along region boundaries, which a smooth random
   warp plus fine jitter displaces by a few pixels (a network's outlines are blurred);
2. small and thin objects: a region under ``small_px`` pixels, or thinner than ``thin_px``
   pixels, is often missed, swallowed by what surrounds it;
3. confusions between visually similar classes, drawn from ``CONFUSION`` (a documented
   table: rows = true label, weights over the wrong labels), for whole objects: persistently
   (the same object is misread the same way from every viewpoint, as a network misreads what
   looks the same) and per view; large regions are rarely mistaken whole, and wall, floor
   and ceiling never (their errors are along their outlines);
4. a few spurious blobs, each of a class the table confuses with what lies under it.

Level 1.0 is the calibrated default: pixel accuracy 0.78-0.82 over random views of every
preset; per-class IoU and mean IoU are in the noise table of ``make bench``
(runs/bench/noise.md) and checked in tests/test_noise.py.
"""
from __future__ import annotations

import functools

import cv2
import numpy as np

from egoloc.labels import LABEL_ID, LABELS
from egoloc.scene_graph import label_regions

_L = LABEL_ID
# How PSPNet-like segmenters confuse the 10 meta labels on indoor scenes: for each true label,
# relative weights of the wrong labels it is read as (a door is mostly read as wall, a sofa as
# a bed or armchair-like "other", a TV as a dark "other" or wall). Rows need not sum to one.
CONFUSION = {
    _L["wall"]: {_L["door"]: 3, _L["other"]: 2, _L["ceiling"]: 1},
    _L["floor"]: {_L["other"]: 3, _L["wall"]: 1},
    _L["ceiling"]: {_L["wall"]: 1},
    _L["bed"]: {_L["sofa"]: 3, _L["other"]: 2},
    _L["door"]: {_L["wall"]: 4, _L["other"]: 1},
    _L["table"]: {_L["other"]: 4, _L["sofa"]: 1},
    _L["sofa"]: {_L["bed"]: 2, _L["other"]: 2},
    _L["refrigerator"]: {_L["other"]: 3, _L["door"]: 1},
    _L["tv"]: {_L["other"]: 3, _L["wall"]: 1},
    _L["other"]: {_L["table"]: 2, _L["wall"]: 2, _L["door"]: 1, _L["sofa"]: 1},
}
STRUCTURE = (_L["wall"], _L["floor"], _L["ceiling"])   # never misread whole
_IS_STRUCTURE = np.isin(np.arange(256), STRUCTURE).astype(np.uint8)   # a cv2.LUT table


def _confusion_cdf():
    """(10, 10) cumulative wrong-label probabilities per true label, from CONFUSION."""
    table = np.zeros((len(LABELS), len(LABELS)))
    for true, row in CONFUSION.items():
        for wrong, weight in row.items():
            table[true, wrong] = weight
    cdf = np.cumsum(table, axis=1)
    return cdf / cdf[:, -1:]           # the last column exactly 1.0


_CDF = _confusion_cdf()


def confused(label, u):
    """The wrong label that true ``label`` is read as, for a uniform draw ``u`` in [0, 1)."""
    return int(np.searchsorted(_CDF[label], u, side="right"))


@functools.lru_cache(maxsize=4)
def _pixel_grid(h, w):
    """Pixel coordinate maps (u, v) as float32 (H, W) arrays, for cv2.remap."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    u.flags.writeable = v.flags.writeable = False
    return u, v


MAX_LEVEL = 4.0   # past it every relabelling probability has saturated; only blobs keep growing


class SegmentationNoise:
    """Seeded segmentation-noise model; call it on a (H, W) uint8 label view.

    Whole-object confusions have two parts: persistent (each object, a box other than wall,
    floor or ceiling, is with probability p_object always seen as one wrong class from
    ``CONFUSION``, decided once per object by ``seed``; needs the box ids of the view,
    ``ids``, else it is skipped) and transient (any region, with probability p_swap in one
    view). Both are scaled by big_px / area for regions over big_px pixels; wall, floor and
    ceiling are never misread whole. Per view: a region
    under small_px pixels or thinner than thin_px pixels is missed with probability p_miss,
    boundaries move by about warp_px pixels (standard deviation of a field smooth over
    warp_cell_px pixels) plus jitter_px of fine jitter, and on average n_blobs spurious blobs appear. ``level`` scales
    every effect: 0 = clean, 1 = the calibrated PSPNet-like default.

    Calibration (simulator 5, against single-view validation accuracy only): per-view swaps
    are off by default (p_swap 0) and spurious blobs rare (n_blobs 0.5), since a network
    misreads an object the same way from every viewpoint; the pixel error they made is moved
    into the boundary band (warp_px 23), where a network makes most of its errors, and more of
    it onto the outlines of objects than onto the straight lines between wall, floor and
    ceiling (structure_scale 0.45).
    """

    def __init__(self, level=1.0, seed=0, p_object=0.2, p_swap=0.0, p_miss=0.3,
                 small_px=600, thin_px=8, big_px=6000, warp_px=23.0, warp_cell_px=32,
                 jitter_px=3.0, n_blobs=0.5, structure_scale=0.45, max_objects=1 << 16):
        if not 0 <= level <= MAX_LEVEL:
            raise ValueError(f"noise level must be a number in 0..{MAX_LEVEL:g} (0 = clean, "
                             f"1 = PSPNet-like), got {level}")
        self.level = float(level)
        self.seed = seed
        self.p_object, self.p_swap, self.p_miss = p_object, p_swap, p_miss
        self.small_px, self.thin_px, self.big_px = small_px, thin_px, big_px
        self.warp_px, self.jitter_px, self.n_blobs = warp_px, jitter_px, n_blobs
        self.warp_cell_px, self.structure_scale = warp_cell_px, structure_scale
        self._rng = np.random.default_rng(seed)
        objects = np.random.default_rng([seed, 1])
        self._object_u = objects.random(max_objects)       # persistent draw per box index
        self._object_pick = objects.random(max_objects)    # which wrong class it becomes

    def __call__(self, labels, rng=None, ids=None):
        """Perceived labels (H, W) uint8 for clean ``labels`` (and the box index seen at each
        pixel, ``ids``, for the persistent part); ``rng`` overrides the model's own
        seeded generator for the per-view part."""
        labels = np.asarray(labels, dtype=np.uint8)
        if self.level == 0:
            return labels.copy()
        rng = self._rng if rng is None else rng
        out = self._regions(labels, ids, rng)
        lv = self.level
        out = self._warp(out, rng, self.warp_px * lv, self.warp_cell_px, self.jitter_px * lv,
                         self.structure_scale)
        self._blobs(out, rng, self.n_blobs * lv)
        return out

    def _regions(self, labels, ids, rng):
        lv = self.level
        p_object, p_swap, p_miss = (min(1.0, p * lv) for p in
                                    (self.p_object, self.p_swap, self.p_miss))
        out = labels.copy()
        kernel = np.ones((5, 5), np.uint8)
        comp, region_label, area, bbox, first = label_regions(labels)
        flat_ids = None if ids is None else np.asarray(ids).ravel()
        for k in range(len(area)):
            u, pick = rng.random(), rng.random()
            lab = int(region_label[k])
            x0, y0 = max(bbox[k, 0] - 2, 0), max(bbox[k, 1] - 2, 0)   # 2 px margin holds
            x1, y1 = bbox[k, 2] + 3, bbox[k, 3] + 3                   # the region's ring
            big = min(1.0, self.big_px / area[k])
            thin = min(bbox[k, 2] - bbox[k, 0], bbox[k, 3] - bbox[k, 1]) + 1 < self.thin_px
            if (area[k] < self.small_px or thin) and u < p_miss:
                mask = comp[y0:y1, x0:x1] == k
                ring = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool) & ~mask
                around = labels[y0:y1, x0:x1][ring]
                if around.size:
                    out[y0:y1, x0:x1][mask] = np.bincount(around, minlength=len(LABELS)).argmax()
                continue
            obj = -1 if flat_ids is None or lab in STRUCTURE else int(flat_ids[first[k]])
            if obj >= 0 and self._object_u[obj] < p_object * big:
                new = confused(lab, self._object_pick[obj])
            elif lab not in STRUCTURE and u < p_swap * big:
                new = confused(lab, pick)
            else:
                continue
            out[y0:y1, x0:x1][comp[y0:y1, x0:x1] == k] = new
        return out

    @staticmethod
    def _warp(labels, rng, warp_px, cell_px, jitter_px, structure_scale):
        """Labels resampled through a smooth random displacement field; where the result
        and the source both are wall, floor or ceiling, through ``structure_scale`` times the
        field (a network draws the long straight lines between them better)."""
        h, w = labels.shape
        grid_u, grid_v = _pixel_grid(h, w)
        mid = (w // 4, h // 4)
        fields = []
        for _ in range(2):
            coarse = rng.normal(0.0, warp_px, size=(h // cell_px + 2, w // cell_px + 2))
            field = cv2.resize(coarse.astype(np.float32), mid, interpolation=cv2.INTER_CUBIC)
            field += rng.normal(0.0, jitter_px, size=(mid[1], mid[0])).astype(np.float32)
            fields.append(cv2.resize(field, (w, h), interpolation=cv2.INTER_LINEAR))
        out = cv2.remap(labels, grid_u + fields[0], grid_v + fields[1], cv2.INTER_NEAREST,
                        borderMode=cv2.BORDER_REFLECT)
        weak = cv2.remap(labels, grid_u + structure_scale * fields[0],
                         grid_v + structure_scale * fields[1], cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_REFLECT)
        both = cv2.bitwise_and(cv2.LUT(out, _IS_STRUCTURE), cv2.LUT(weak, _IS_STRUCTURE))
        return cv2.copyTo(weak, both, out)

    @staticmethod
    def _blobs(labels, rng, mean_count):
        h, w = labels.shape
        for _ in range(rng.poisson(mean_count)):
            centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            axes = (int(rng.integers(6, 30)), int(rng.integers(6, 30)))
            under = int(labels[centre[1], centre[0]])
            cv2.ellipse(labels, centre, axes, float(rng.uniform(0, 180)), 0, 360,
                        confused(under, rng.random()), -1)


def pixel_accuracy(clean, noisy):
    """Fraction of pixels whose perceived label equals the clean one."""
    return float(np.mean(np.asarray(clean) == np.asarray(noisy)))


def confusion_matrix(clean, noisy, n_labels=len(LABELS)):
    """(n_labels, n_labels) int64 counts, rows = clean label, columns = perceived label."""
    idx = np.asarray(clean, np.int64).ravel() * n_labels + np.asarray(noisy, np.int64).ravel()
    return np.bincount(idx, minlength=n_labels * n_labels).reshape(n_labels, n_labels)


def class_iou(conf):
    """(n_labels,) IoU per label of a confusion matrix; NaN for labels absent from the clean
    views."""
    tp = np.diag(conf).astype(float)
    union = conf.sum(0) + conf.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(conf.sum(1) > 0, tp / union, np.nan)


def mean_iou(conf):
    """Mean IoU over labels present in the clean views of a confusion matrix."""
    return float(np.nanmean(class_iou(conf)))
