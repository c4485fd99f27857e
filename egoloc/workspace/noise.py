"""Segmentation noise: clean label views -> what a PSPNet-like segmenter would output.

The paper parses the output of a PSPNet (ResNet-50, ADE20K: about 80 % pixel accuracy). Four
seeded effects imitate its typical errors, each scaled by ``level`` (0 = clean):

1. whole regions given a plausible wrong class (table<->other, sofa<->bed, door<->wall, ...);
2. small objects missed, swallowed by their surroundings;
3. ragged, displaced boundaries (a smooth random warp plus fine jitter);
4. spurious blobs of a wrong class.

Level 1.0 is the calibrated default: pixel accuracy 0.78-0.82 over random views of the presets
(see ``egoloc noise-stats`` and tests/test_noise.py).
"""
from __future__ import annotations

import functools

import cv2
import numpy as np
from numba import njit

from egoloc import LABEL_ID, LABELS

_L = LABEL_ID
# Plausible confusions of each label, as PSPNet makes them on indoor ADE20K scenes.
CONFUSION = {
    _L["wall"]: (_L["door"], _L["other"], _L["ceiling"]),
    _L["floor"]: (_L["other"], _L["wall"]),
    _L["ceiling"]: (_L["wall"],),
    _L["bed"]: (_L["sofa"], _L["other"]),
    _L["door"]: (_L["wall"], _L["other"]),
    _L["table"]: (_L["other"], _L["sofa"]),
    _L["sofa"]: (_L["bed"], _L["other"]),
    _L["refrigerator"]: (_L["other"], _L["door"]),
    _L["tv"]: (_L["other"], _L["wall"]),
    _L["other"]: (_L["table"], _L["wall"], _L["door"], _L["sofa"]),
}
SPURIOUS = (_L["other"], _L["wall"], _L["table"], _L["door"])


@njit(cache=True)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@njit(cache=True)
def label_regions(img):
    """8-connected regions of equal label, by union-find over the runs of each row.

    Returns comp (H, W) int32 region id per pixel, and per region: label, area (px) and
    bounding box (u0, v0, u1, v1) inclusive, as (n,) and (n, 4) int64 arrays; regions are
    numbered in raster order of their first pixel.
    """
    h, w = img.shape
    max_runs = h * w
    r_row = np.empty(max_runs, np.int64)
    r_u0 = np.empty(max_runs, np.int64)
    r_u1 = np.empty(max_runs, np.int64)
    parent = np.empty(max_runs, np.int64)
    n_runs = 0
    prev0 = prev1 = 0                       # runs [prev0, prev1) belong to the previous row
    for v in range(h):
        row0 = n_runs
        u = 0
        while u < w:
            lab = img[v, u]
            e = u
            while e + 1 < w and img[v, e + 1] == lab:
                e += 1
            r_row[n_runs], r_u0[n_runs], r_u1[n_runs] = v, u, e
            parent[n_runs] = n_runs
            # join runs of the row above with the same label touching [u - 1, e + 1]
            for j in range(prev0, prev1):
                if r_u1[j] < u - 1:
                    continue
                if r_u0[j] > e + 1:
                    break
                if img[v - 1, r_u0[j]] == lab:
                    a, b = _find(parent, n_runs), _find(parent, j)
                    if a != b:
                        parent[max(a, b)] = min(a, b)
            n_runs += 1
            u = e + 1
        prev0, prev1 = row0, n_runs
    comp = np.empty((h, w), np.int32)
    ids = np.full(n_runs, -1, np.int64)
    n = 0
    for r in range(n_runs):
        root = _find(parent, r)
        if ids[root] < 0:
            ids[root] = n
            n += 1
    label = np.empty(n, np.int64)
    area = np.zeros(n, np.int64)
    bbox = np.empty((n, 4), np.int64)
    bbox[:, 0] = w
    bbox[:, 1] = h
    bbox[:, 2] = -1
    bbox[:, 3] = -1
    for r in range(n_runs):
        k = ids[_find(parent, r)]
        v, u0, u1 = r_row[r], r_u0[r], r_u1[r]
        comp[v, u0:u1 + 1] = k
        label[k] = img[v, u0]
        area[k] += u1 - u0 + 1
        bbox[k, 0] = min(bbox[k, 0], u0)
        bbox[k, 1] = min(bbox[k, 1], v)
        bbox[k, 2] = max(bbox[k, 2], u1)
        bbox[k, 3] = max(bbox[k, 3], v)
    return comp, label, area, bbox


@functools.lru_cache(maxsize=4)
def _pixel_grid(h, w):
    """Pixel coordinate maps (u, v) as float32 (H, W) arrays, for cv2.remap."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    u.flags.writeable = v.flags.writeable = False
    return u, v


class SegmentationNoise:
    """Seeded segmentation-noise model; call it on a (H, W) uint8 label view.

    level: error strength, 0 = clean, 1 = calibrated PSPNet-like default.
    At level 1: a region is relabelled with probability p_swap (times big_px / area for
    regions over big_px pixels: large surfaces are rarely mistaken whole), a region under
    small_px pixels is missed with probability p_miss, boundaries move by about warp_px
    pixels (standard deviation), and on average n_blobs spurious blobs appear.
    """

    def __init__(self, level=1.0, seed=0, p_swap=0.3, p_miss=0.3, small_px=1500,
                 big_px=8000, warp_px=6.0, jitter_px=2.0, n_blobs=1.6):
        if not np.isfinite(level) or level < 0:
            raise ValueError(f"noise level must be a finite number >= 0, got {level}")
        self.level = float(level)
        self.seed = seed
        self.p_swap, self.p_miss, self.small_px, self.big_px = p_swap, p_miss, small_px, big_px
        self.warp_px, self.jitter_px, self.n_blobs = warp_px, jitter_px, n_blobs
        self._rng = np.random.default_rng(seed)

    def __call__(self, labels, rng=None):
        """Perceived labels (H, W) uint8 for clean ``labels``; ``rng`` overrides the model's
        own seeded generator."""
        labels = np.asarray(labels, dtype=np.uint8)
        if self.level == 0:
            return labels.copy()
        rng = self._rng if rng is None else rng
        lv = self.level
        out = self._regions(labels, rng, min(1.0, self.p_swap * lv), min(1.0, self.p_miss * lv))
        out = self._warp(out, rng, self.warp_px * lv, self.jitter_px * lv)
        self._blobs(out, rng, self.n_blobs * lv)
        return out

    def _regions(self, labels, rng, p_swap, p_miss):
        out = labels.copy()
        kernel = np.ones((5, 5), np.uint8)
        comp, region_label, area, bbox = label_regions(labels)
        for k in range(len(area)):
            u = rng.random()
            lab = int(region_label[k])
            x0, y0 = max(bbox[k, 0] - 2, 0), max(bbox[k, 1] - 2, 0)   # 2 px margin holds
            x1, y1 = bbox[k, 2] + 3, bbox[k, 3] + 3                   # the region's ring
            if area[k] < self.small_px and u < p_miss:
                mask = comp[y0:y1, x0:x1] == k
                ring = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool) & ~mask
                around = labels[y0:y1, x0:x1][ring]
                if around.size:
                    out[y0:y1, x0:x1][mask] = np.bincount(around, minlength=len(LABELS)).argmax()
            elif u < p_swap * min(1.0, self.big_px / area[k]):
                out[y0:y1, x0:x1][comp[y0:y1, x0:x1] == k] = rng.choice(CONFUSION[lab])
        return out

    @staticmethod
    def _warp(labels, rng, warp_px, jitter_px):
        h, w = labels.shape
        grid_u, grid_v = _pixel_grid(h, w)
        mid = (w // 4, h // 4)
        fields = []
        for _ in range(2):
            coarse = rng.normal(0.0, warp_px, size=(h // 32 + 2, w // 32 + 2)).astype(np.float32)
            field = cv2.resize(coarse, mid, interpolation=cv2.INTER_CUBIC)
            field += rng.normal(0.0, jitter_px, size=(mid[1], mid[0])).astype(np.float32)
            fields.append(cv2.resize(field, (w, h), interpolation=cv2.INTER_LINEAR))
        return cv2.remap(labels, grid_u + fields[0], grid_v + fields[1], cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_REFLECT)

    @staticmethod
    def _blobs(labels, rng, mean_count):
        h, w = labels.shape
        for _ in range(rng.poisson(mean_count)):
            centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            axes = (int(rng.integers(6, 30)), int(rng.integers(6, 30)))
            cv2.ellipse(labels, centre, axes, float(rng.uniform(0, 180)), 0, 360,
                        int(rng.choice(SPURIOUS)), -1)


def pixel_accuracy(clean, noisy):
    """Fraction of pixels whose perceived label equals the clean one."""
    return float(np.mean(np.asarray(clean) == np.asarray(noisy)))


def confusion_matrix(clean, noisy, n_labels=len(LABELS)):
    """(n_labels, n_labels) int64 counts, rows = clean label, columns = perceived label."""
    idx = np.asarray(clean, np.int64).ravel() * n_labels + np.asarray(noisy, np.int64).ravel()
    return np.bincount(idx, minlength=n_labels * n_labels).reshape(n_labels, n_labels)


def mean_iou(conf):
    """Mean IoU over labels present in the clean views of a confusion matrix."""
    tp = np.diag(conf).astype(float)
    union = conf.sum(0) + conf.sum(1) - tp
    present = conf.sum(1) > 0
    return float(np.mean(tp[present] / union[present]))
