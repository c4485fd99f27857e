"""Semantic view -> egocentric topological map (paper §3.2).

Nodes are the connected part regions (8-connectivity) of each label, regions under
``min_area`` pixels dropped; a node's feature is the one-hot of
``label * 27 + size * 9 + location`` (270 values); two nodes share an edge when their
bounding boxes overlap.

Connected components come from a Numba run-length union-find rather than
``cv2.connectedComponentsWithStats``: the two give the same regions (tested), and the union-find
meets the parse-rate budget that OpenCV's statistics pass misses (docs/design/scene_graph.md).
"""
from dataclasses import dataclass

import numpy as np
from numba import njit
from numba.cpython.unsafe.numbers import trailing_zeros

from egoloc.labels import LABELS

N_LABELS = len(LABELS)
N_SIZES = 3
N_LOCATIONS = 9
N_FEATURES = N_LABELS * N_SIZES * N_LOCATIONS  # 270


def one_hot(features) -> np.ndarray:
    """(n, 270) float32 one-hot rows of node feature ids (n,)."""
    features = np.asarray(features, np.int64).reshape(-1)
    x = np.zeros((features.size, N_FEATURES), np.float32)
    x[np.arange(features.size), features] = 1.0
    return x


@dataclass(frozen=True, eq=False)
class EgoMap:
    """An egocentric topological map.

    x: (n, 270) float32 one-hot node features; edge_index: (2, m) int64 (source, target),
    both directions of every undirected edge, no self-loops; node_labels: (n,) int64;
    boxes: (n, 4) int64 inclusive pixel bounding boxes (u0, v0, u1, v1).
    """
    x: np.ndarray
    edge_index: np.ndarray
    node_labels: np.ndarray
    boxes: np.ndarray

    @property
    def n_nodes(self) -> int:
        return self.x.shape[0]

    @classmethod
    def from_features(cls, features, edges=(), boxes=None) -> "EgoMap":
        """Build a map from node feature ids (n,) and undirected pairs (m, 2) (both directions
        are added); boxes default to zeros. For tests and synthetic data."""
        features = np.asarray(features, np.int64).reshape(-1)
        n = features.size
        x = one_hot(features)
        pairs = np.asarray(edges, np.int64).reshape(-1, 2)
        edge_index = np.concatenate([pairs.T, pairs.T[::-1]], axis=1)
        if boxes is None:
            boxes = np.zeros((n, 4), np.int64)
        return cls(x, edge_index, features // (N_SIZES * N_LOCATIONS), np.asarray(boxes, np.int64))


@njit(cache=True)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@njit(cache=True)
def label_regions(img, with_comp=True):
    """8-connected regions of equal label, by union-find over the runs of each row.

    Returns comp (H, W) int32 region id per pixel ((0, 0) without ``with_comp``), and per
    region: label, area (px), bounding box (u0, v0, u1, v1) inclusive and first pixel (flat
    index v * W + u), as (n,), (n,), (n, 4) and (n,) int64 arrays; regions are numbered in
    raster order of their first pixel.
    """
    comp = np.empty(img.shape if with_comp else (0, 0), np.int32)
    return (comp,) + regions_into(img, comp)


@njit(cache=True)
def regions_into(img, comp):
    """``label_regions`` writing the region ids into ``comp`` (H, W) int32 (nowhere when it
    is (0, 0)); returns the per-region arrays."""
    with_comp = comp.shape[0] > 0
    h, w = img.shape
    max_runs = h * w
    r_row = np.empty(max_runs, np.int64)
    r_u0 = np.empty(max_runs, np.int64)
    r_u1 = np.empty(max_runs, np.int64)
    r_lab = np.empty(max_runs, np.uint8)
    parent = np.empty(max_runs, np.int64)
    # run ends of a row as bytes (1 where the next pixel differs), read 8 at a time
    ends = np.zeros(-(-w // 8) * 8, np.uint8)
    words = ends.view(np.uint64)
    n_runs = 0
    prev0 = prev1 = 0                       # runs [prev0, prev1) belong to the previous row
    for v in range(h):
        row = img[v]
        for u in range(w - 1):
            ends[u] = row[u] != row[u + 1]
        ends[w - 1] = 1
        row0 = n_runs
        j0 = prev0                          # the first run above that can still touch one here
        u = 0
        for k in range(len(words)):
            word = words[k]
            while word:
                e = 8 * k + trailing_zeros(word) // 8
                word &= word - np.uint64(1)
                lab = row[u]
                r_row[n_runs], r_u0[n_runs], r_u1[n_runs], r_lab[n_runs] = v, u, e, lab
                parent[n_runs] = n_runs
                # join runs of the row above with the same label touching [u - 1, e + 1]
                while j0 < prev1 and r_u1[j0] < u - 1:
                    j0 += 1
                for j in range(j0, prev1):
                    if r_u0[j] > e + 1:
                        break
                    if r_lab[j] == lab:
                        a, b = _find(parent, n_runs), _find(parent, j)
                        if a != b:
                            parent[max(a, b)] = min(a, b)
                n_runs += 1
                u = e + 1
        prev0, prev1 = row0, n_runs
    ids = np.full(n_runs, -1, np.int64)
    n = 0
    first = np.empty(n_runs, np.int64)
    for r in range(n_runs):
        root = _find(parent, r)
        if ids[root] < 0:           # the root is the set's first run in raster order
            ids[root] = n
            first[n] = r_row[r] * w + r_u0[r]
            n += 1
        ids[r] = ids[root]          # roots precede their runs: every run gets its region
    label = np.empty(n, np.int64)
    area = np.zeros(n, np.int64)
    bbox = np.empty((n, 4), np.int64)
    bbox[:, 0] = w
    bbox[:, 1] = h
    bbox[:, 2] = -1
    bbox[:, 3] = -1
    for r in range(n_runs):
        k = ids[r]
        v, u0, u1 = r_row[r], r_u0[r], r_u1[r]
        if with_comp:
            for u in range(u0, u1 + 1):
                comp[v, u] = k
        label[k] = r_lab[r]
        area[k] += u1 - u0 + 1
        bbox[k, 0] = min(bbox[k, 0], u0)
        bbox[k, 1] = min(bbox[k, 1], v)
        bbox[k, 2] = max(bbox[k, 2], u1)
        bbox[k, 3] = max(bbox[k, 3], v)
    return label, area, bbox, first[:n]


def parse(labels: np.ndarray, min_area: int = 100) -> EgoMap:
    """Parse an (H, W) semantic view (label ids 0..9) into an EgoMap; regions with fewer than
    ``min_area`` pixels are dropped. Nodes are ordered by label, then by the raster position
    of each region's first pixel."""
    labels = np.asarray(labels)
    if labels.ndim != 2:
        raise ValueError(f"labels must be a 2-D (H, W) array, got shape {labels.shape}")
    if labels.dtype != np.uint8:
        if not np.issubdtype(labels.dtype, np.integer):
            raise ValueError(f"labels must be integer label ids, got dtype {labels.dtype}")
        if labels.size and (labels.min() < 0 or labels.max() >= N_LABELS):
            raise ValueError(f"labels must be in 0..{N_LABELS - 1}, "
                             f"got {labels.min()}..{labels.max()}")
        labels = labels.astype(np.uint8)
    H, W = labels.shape
    if labels.size and labels.max() >= N_LABELS:
        raise ValueError(f"labels must be in 0..{N_LABELS - 1}, got {labels.max()}")
    _, region_label, area, bbox, _ = label_regions(np.ascontiguousarray(labels), False)
    keep, features, edge_index = _graph(region_label, area, bbox, min_area, H, W)
    return EgoMap(one_hot(features), edge_index, region_label[keep], bbox[keep])


def parse_many(views: np.ndarray, min_area: int = 100):
    """The EgoMaps of (n, H, W) uint8 views as flat arrays, without EgoMap objects: node
    feature ids (N,), node boxes (N, 4), directed edges (M, 2) (all int64) and the offsets
    ``node_ptr`` and ``edge_ptr`` (n + 1,) of each view's nodes and edges; view i's map is
    ``parse(views[i])`` (its ``x`` the one-hot of its feature ids, its edges its
    ``edge_index.T``)."""
    views = np.ascontiguousarray(views)
    if views.ndim != 3 or views.dtype != np.uint8:
        raise ValueError(f"views must be an (n, H, W) uint8 array, got {views.dtype} "
                         f"{views.shape}")
    features, boxes, edges, node_ptr, edge_ptr, top = _parse_many(views, min_area)
    if top >= N_LABELS:
        raise ValueError(f"labels must be in 0..{N_LABELS - 1}, got {top}")
    return {"features": features, "boxes": boxes, "edges": edges, "node_ptr": node_ptr,
            "edge_ptr": edge_ptr}


@njit(cache=True)
def _parse_many(views, min_area):
    """``parse_many``'s kernel; also returns the highest region label of the views (the
    caller refuses labels past N_LABELS; parsing stops at the first such view)."""
    n, H, W = views.shape
    node_ptr = np.zeros(n + 1, np.int64)
    edge_ptr = np.zeros(n + 1, np.int64)
    nodes = np.empty((16 * n, 5), np.int64)        # feature id, then the box
    edges = np.empty((64 * n, 2), np.int64)
    top = 0
    for i in range(n):
        _, region_label, area, bbox, _ = label_regions(views[i], False)
        for lab in region_label:
            top = max(top, lab)
        if top >= N_LABELS:
            break
        keep, features, pairs = _graph(region_label, area, bbox, min_area, H, W)
        a, b = node_ptr[i], node_ptr[i] + len(keep)
        if b > len(nodes):
            nodes = _grown(nodes, b)
        nodes[a:b, 0] = features
        nodes[a:b, 1:] = bbox[keep]
        node_ptr[i + 1] = b
        c, d = edge_ptr[i], edge_ptr[i] + pairs.shape[1]
        if d > len(edges):
            edges = _grown(edges, d)
        edges[c:d] = pairs.T
        edge_ptr[i + 1] = d
    nodes = nodes[:node_ptr[n]]
    return (nodes[:, 0].copy(), nodes[:, 1:].copy(), edges[:edge_ptr[n]].copy(), node_ptr,
            edge_ptr, top)


@njit(cache=True)
def _grown(rows, need):
    """A copy of ``rows`` (2-D, rows first) with room for at least ``need`` rows."""
    out = np.empty((max(need, 2 * len(rows)), rows.shape[1]), rows.dtype)
    out[:len(rows)] = rows
    return out


@njit(cache=True)
def _graph(region_label, area, bbox, min_area, H, W):
    """Nodes kept (regions of >= min_area px, ordered by label, then by region id), their
    feature ids and the (2, m) directed edges between nodes whose bounding boxes overlap."""
    keep = np.empty(len(area), np.int64)
    n = 0
    for lab in range(N_LABELS):
        for k in range(len(area)):
            if region_label[k] == lab and area[k] >= min_area:
                keep[n] = k
                n += 1
    keep = keep[:n]
    features = np.empty(n, np.int64)
    for i in range(n):
        u0, v0, u1, v1 = bbox[keep[i], 0], bbox[keep[i], 1], bbox[keep[i], 2], bbox[keep[i], 3]
        # size: bbox area S against S_o = H W / 16; integer arithmetic, no rounding
        s16 = 16 * (u1 - u0 + 1) * (v1 - v0 + 1)
        size = (s16 >= H * W) + (s16 >= 6 * H * W)
        # location: bbox centre ((u0 + u1 + 1) / 2 in pixel-edge coordinates) in a 3x3 grid
        col = 3 * (u0 + u1 + 1) // (2 * W)
        row = 3 * (v0 + v1 + 1) // (2 * H)
        features[i] = (region_label[keep[i]] * (N_SIZES * N_LOCATIONS) + size * N_LOCATIONS
                       + row * 3 + col)
    m = 0
    for count in range(2):              # count the edges, then fill them (no n x n buffer)
        if count:
            edges = np.empty((2, m), np.int64)
            m = 0
        for i in range(n):
            a = bbox[keep[i]]
            for j in range(n):
                b = bbox[keep[j]]
                if i != j and a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]:
                    if count:
                        edges[0, m], edges[1, m] = i, j
                    m += 1
    return keep, features, edges

