"""Segmentation noise: clean label views -> what a PSPNet-like segmenter would output.

The paper parses the output of a PSPNet (ResNet-50, ADE20K: about 80 % pixel accuracy). Four
seeded effects imitate its typical errors, each scaled by ``level`` (0 = clean):

1. whole regions given a plausible wrong class (table<->other, sofa<->bed, door<->wall, ...),
   the same object consistently so (a segmenter misreads what it sees the same way twice);
2. small objects missed, swallowed by their surroundings;
3. ragged, displaced boundaries (a smooth random warp plus fine jitter);
4. spurious blobs of a wrong class.

Level 1.0 is the calibrated default: pixel accuracy 0.78-0.82 over random views of the presets
(see the noise table of ``make bench`` and tests/test_noise.py).
"""
from __future__ import annotations

import functools

import cv2
import numpy as np

from egoloc.labels import LABEL_ID, LABELS
from egoloc.scene_graph import label_regions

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
STRUCTURE = (_L["wall"], _L["floor"], _L["ceiling"])   # never persistently misread


@functools.lru_cache(maxsize=4)
def _pixel_grid(h, w):
    """Pixel coordinate maps (u, v) as float32 (H, W) arrays, for cv2.remap."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    u.flags.writeable = v.flags.writeable = False
    return u, v


MAX_LEVEL = 4.0   # past it every relabelling probability has saturated; only blobs keep growing


class SegmentationNoise:
    """Seeded segmentation-noise model; call it on a (H, W) uint8 label view.

    A real segmenter's mistakes are not independent from view to view: the same object,
    looking the same, tends to be misread the same way. So region relabelling has two parts:

    - persistent: each object (box other than wall, floor, ceiling) of the workspace is,
      with probability p_object, always seen as one fixed plausible wrong class, decided
      once per object by ``seed`` (needs the box ids of the view, ``ids``; without them
      this part is skipped);
    - transient: any region is relabelled with probability p_swap in a single view.

    Both are scaled by big_px / area for regions over big_px pixels (large surfaces are
    rarely mistaken whole). Also per view: a region under small_px pixels is missed with
    probability p_miss, boundaries move by about warp_px pixels (standard deviation), and on
    average n_blobs spurious blobs appear. ``level`` scales every effect: 0 = clean, 1 = the
    calibrated PSPNet-like default.
    """

    def __init__(self, level=1.0, seed=0, p_object=0.3, p_swap=0.2, p_miss=0.3,
                 small_px=1500, big_px=8000, warp_px=6.0, jitter_px=2.0, n_blobs=1.8,
                 max_objects=1 << 16):
        if not 0 <= level <= MAX_LEVEL:
            raise ValueError(f"noise level must be a number in 0..{MAX_LEVEL:g} (0 = clean, "
                             f"1 = PSPNet-like), got {level}")
        self.level = float(level)
        self.seed = seed
        self.p_object, self.p_swap, self.p_miss = p_object, p_swap, p_miss
        self.small_px, self.big_px = small_px, big_px
        self.warp_px, self.jitter_px, self.n_blobs = warp_px, jitter_px, n_blobs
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
        out = self._warp(out, rng, self.warp_px * lv, self.jitter_px * lv)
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
            u = rng.random()
            lab = int(region_label[k])
            x0, y0 = max(bbox[k, 0] - 2, 0), max(bbox[k, 1] - 2, 0)   # 2 px margin holds
            x1, y1 = bbox[k, 2] + 3, bbox[k, 3] + 3                   # the region's ring
            big = min(1.0, self.big_px / area[k])
            if area[k] < self.small_px and u < p_miss:
                mask = comp[y0:y1, x0:x1] == k
                ring = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool) & ~mask
                around = labels[y0:y1, x0:x1][ring]
                if around.size:
                    out[y0:y1, x0:x1][mask] = np.bincount(around, minlength=len(LABELS)).argmax()
                continue
            wrong = CONFUSION[lab]
            obj = -1 if flat_ids is None or lab in STRUCTURE else int(flat_ids[first[k]])
            if obj >= 0 and self._object_u[obj] < p_object * big:
                new = wrong[int(self._object_pick[obj] * len(wrong))]
            elif u < p_swap * big:
                new = wrong[int(rng.integers(len(wrong)))]
            else:
                continue
            out[y0:y1, x0:x1][comp[y0:y1, x0:x1] == k] = new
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
