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

import cv2
import numpy as np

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


class SegmentationNoise:
    """Seeded segmentation-noise model; call it on a (H, W) uint8 label view.

    level: error strength, 0 = clean, 1 = calibrated PSPNet-like default.
    At level 1: a region is relabelled with probability p_swap (times big_px / area for
    regions over big_px pixels: large surfaces are rarely mistaken whole), a region under
    small_px pixels is missed with probability p_miss, boundaries move by about warp_px
    pixels (standard deviation), and on average n_blobs spurious blobs appear.
    """

    def __init__(self, level=1.0, seed=0, p_swap=0.35, p_miss=0.3, small_px=1500,
                 big_px=8000, warp_px=6.0, jitter_px=2.0, n_blobs=2.0):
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
        for lab in np.unique(labels):
            n, comp, stats, _ = cv2.connectedComponentsWithStats(
                (labels == lab).astype(np.uint8), connectivity=8)
            for k in range(1, n):
                u = rng.random()
                x, y, w, h, area = stats[k]
                if area < self.small_px and u < p_miss:
                    # a 2 px margin around the region's bounding box holds its ring
                    y0, y1 = max(y - 2, 0), min(y + h + 2, labels.shape[0])
                    x0, x1 = max(x - 2, 0), min(x + w + 2, labels.shape[1])
                    mask = comp[y0:y1, x0:x1] == k
                    ring = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool) & ~mask
                    around = labels[y0:y1, x0:x1][ring]
                    if around.size:
                        out[y0:y1, x0:x1][mask] = np.bincount(around, minlength=len(LABELS)).argmax()
                elif u < p_swap * min(1.0, self.big_px / area):
                    out[y:y + h, x:x + w][comp[y:y + h, x:x + w] == k] = rng.choice(CONFUSION[int(lab)])
        return out

    @staticmethod
    def _warp(labels, rng, warp_px, jitter_px):
        h, w = labels.shape
        grid_u, grid_v = np.meshgrid(np.arange(w, dtype=np.float32),
                                     np.arange(h, dtype=np.float32))
        fields = []
        for _ in range(2):
            coarse = rng.normal(0.0, warp_px, size=(h // 32 + 2, w // 32 + 2)).astype(np.float32)
            fine = rng.normal(0.0, jitter_px, size=(h // 4, w // 4)).astype(np.float32)
            fields.append(cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
                          + cv2.resize(fine, (w, h), interpolation=cv2.INTER_LINEAR))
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
