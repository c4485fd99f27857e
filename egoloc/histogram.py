"""Semantic-histogram baseline (Guo et al. 2021, as the paper's §4 adapts it).

A map's descriptor counts every 2-hop walk node -> child -> grandchild by its label triple
(D^3 = 1000 bins, the grandchild may be the node itself), L2-normalised. A view scores each
class by its best cosine similarity to that class's training views.
"""
import numpy as np

from egoloc.fileio import ArtifactError, read_npz, write_npz
from egoloc.scene_graph import N_LABELS, EgoMap

FORMAT_VERSION = 2   # 2: a checksummed egoloc.fileio artifact
KIND = "classifier/histogram"
N_BINS = N_LABELS ** 3
NO_VIEWS = -1.0  # score of a class without training views: at or below any cosine


def descriptor(emap: EgoMap) -> np.ndarray:
    """(1000,) float32 L2-normalised counts of 2-hop walks, bin = l(v)*100 + l(c)*10 + l(g)."""
    src, dst = emap.edge_index
    lab = emap.node_labels
    n = emap.n_nodes
    # into[c, a]: edges a-labelled node -> c; out[c, d]: edges c -> d-labelled node
    into = np.bincount(dst * N_LABELS + lab[src], minlength=n * N_LABELS).reshape(n, N_LABELS)
    out = np.bincount(src * N_LABELS + lab[dst], minlength=n * N_LABELS).reshape(n, N_LABELS)
    child = np.zeros((n, N_LABELS))
    child[np.arange(n), lab] = 1.0
    h = np.einsum("ca,cb,cd->abd", into, child, out).reshape(N_BINS).astype(np.float32)
    norm = np.linalg.norm(h)
    return h / norm if norm > 0 else h


class HistogramClassifier:
    """Nearest-neighbour place classifier over semantic histograms (cosine similarity)."""

    def __init__(self, n_classes: int):
        self.n_classes = n_classes

    def fit(self, maps: list[EgoMap], y: np.ndarray) -> "HistogramClassifier":
        """Store the training descriptors (train_desc_, (n, 1000) float32) and labels."""
        y = np.asarray(y, np.int64)
        if len(maps) != len(y):
            raise ValueError(f"{len(maps)} maps but {len(y)} labels")
        if len(y) and (y.min() < 0 or y.max() >= self.n_classes):
            raise ValueError(f"labels must be in 0..{self.n_classes - 1}")
        desc = np.stack([descriptor(m) for m in maps]) if maps else np.zeros((0, N_BINS), np.float32)
        return self._set(desc, y)

    def _set(self, desc, y):
        desc, y = np.asarray(desc, np.float32), np.asarray(y, np.int64)
        if desc.ndim != 2 or desc.shape[1] != N_BINS or y.shape != (len(desc),) or (
                len(y) and (y.min() < 0 or y.max() >= self.n_classes)):
            raise ValueError(f"descriptors must be (n, {N_BINS}) with n labels in "
                             f"0..{self.n_classes - 1}")
        self.train_desc_, self.train_y_ = desc, y
        order = np.argsort(self.train_y_, kind="stable")
        self._sorted_t = np.ascontiguousarray(self.train_desc_[order].T)  # (1000, n) by class
        self._classes, self._starts = np.unique(self.train_y_[order], return_index=True)
        return self

    def scores(self, emap: EgoMap) -> np.ndarray:
        """(K,) float64: per class, the best cosine similarity to its training views.
        Single views are sparse (a few dozen bins), so only their non-zero bins are read."""
        d = descriptor(emap)
        nz = np.flatnonzero(d)
        out = np.full(self.n_classes, NO_VIEWS)
        if len(nz) == 0:
            out[:] = 0.0
        elif len(self._classes):
            sim = d[nz] @ self._sorted_t[nz]
            out[self._classes] = np.maximum.reduceat(sim, self._starts)
        return out

    def scores_batch(self, maps: list[EgoMap]) -> np.ndarray:
        """(n, K) float64 scores of many maps."""
        desc = np.stack([descriptor(m) for m in maps]) if maps else np.zeros((0, N_BINS), np.float32)
        return self._scores(desc)

    def _scores(self, desc, chunk=1024):
        out = np.full((len(desc), self.n_classes), NO_VIEWS)
        if len(self._classes):
            for i in range(0, len(desc), chunk):  # bounds the (chunk, n_train) similarities
                q = desc[i:i + chunk]
                bins = np.flatnonzero(q.any(axis=0))  # descriptors are sparse: few bins used
                sim = q[:, bins] @ self._sorted_t[bins]
                out[i:i + chunk, self._classes] = np.maximum.reduceat(sim, self._starts, axis=1)
        out[~desc.any(axis=1)] = 0.0  # an empty view ranks every class equally
        return out

    def save(self, path, provenance=None) -> str:
        """Write the training set as a checksummed artifact (egoloc.fileio) with
        ``provenance``; returns its checksum."""
        return write_npz(path, KIND, FORMAT_VERSION,
                         {"n_classes": self.n_classes, **(provenance or {})},
                         {"train_desc": self.train_desc_, "train_y": self.train_y_})

    @classmethod
    def load(cls, path, expect=None, rebuild="egoloc train") -> "HistogramClassifier":
        """A classifier written by ``save``, verified (``expect``: provenance it must carry)."""
        remedy = f"rebuild it with `{rebuild}`"
        arrays, meta = read_npz(path, KIND, FORMAT_VERSION, remedy, expect)
        try:
            clf = cls(int(meta["config"]["n_classes"]))._set(arrays["train_desc"],
                                                             arrays["train_y"])
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise ArtifactError(f"{path} holds an inconsistent histogram model ({e}); "
                                f"{remedy}") from None
        clf.checksum_, clf.provenance_ = meta["checksum"], meta["config"]
        return clf
