"""GCN place classifier over egocentric topological maps (paper §3.2).

Two GCN layers (Kipf & Welling; numerically torch_geometric's ``GCNConv`` defaults) with ReLU,
pooling over nodes, a linear head over the K place classes. ``GCN`` is the model in plain torch:
its parameters are the checkpoint and its forward (many maps as one block-diagonal graph,
``collate``) the reference. Training and ``scores_batch`` compute the same function by hand on
one core: ``PackedMaps`` holds every map's normalised adjacency Â = D^-1/2 (A + I) D^-1/2 and
Â X as CSR arrays, built once per call; Numba kernels walk a batch's maps in them forward and
backward (layer 1: Â X W1 is a weighted sum of rows of W1, X being one-hot; layer 2: Â (H W2)),
BLAS does the dense products and a Numba Adam steps the weights in place.
``GCNClassifier.scores`` is a numpy fast path for single views.
"""
import math
from contextlib import contextmanager
from dataclasses import asdict, dataclass

import numpy as np
import scipy.sparse
import torch
import torch.nn.functional as F
from numba import njit
from threadpoolctl import threadpool_limits
from torch import nn
from tqdm.auto import tqdm

from egoloc.fileio import ArtifactError, read_npz, write_npz
from egoloc.scene_graph import N_FEATURES, EgoMap

FORMAT_VERSION = 2   # 2: a checksummed egoloc.fileio artifact (was torch.save)
KIND = "classifier/gcn"
READOUTS = {"mean": 1, "sum+mean": 2}  # readout -> pooled width in units of hidden
PACK_CHUNK = 256     # maps whose node features are stacked at once (kept in cache) while packing


@dataclass
class GCNConfig:
    """Model and training parameters (paper: 2 layers, 5 epochs, batch 32, lr 0.001)."""
    n_classes: int
    in_features: int = N_FEATURES
    hidden: int = 64
    epochs: int = 5
    batch_size: int = 32
    lr: float = 0.001
    seed: int = 0
    # "mean" (DGL's mean_nodes) or "sum+mean" (concatenated; keeps the node count). The paper
    # leaves it open; why sum+mean: docs/design/classifiers.md.
    readout: str = "sum+mean"


class GCNLayer(nn.Module):
    """D^-1/2 (A + I) D^-1/2 X W + b; A[target, source] from edge_index (source, target),
    existing self-loops replaced by one of weight 1, degree counted at the target."""

    def __init__(self, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(in_features, out_features))
        self.bias = nn.Parameter(torch.zeros(out_features))
        nn.init.xavier_uniform_(self.weight)  # glorot, as GCNConv

    def forward(self, x: torch.Tensor, edge_index: torch.Tensor) -> torch.Tensor:
        n = x.shape[0]
        src, dst = edge_index
        keep = src != dst
        loop = torch.arange(n, device=x.device)
        src = torch.cat([src[keep], loop])
        dst = torch.cat([dst[keep], loop])
        deg = torch.zeros(n, dtype=x.dtype, device=x.device).index_add_(
            0, dst, torch.ones(dst.shape[0], dtype=x.dtype, device=x.device))
        dinv = deg.rsqrt()  # deg >= 1 thanks to the self-loops
        h = x @ self.weight
        # index_select, not h[src]: the latter's backward accumulates in a thread-dependent order
        msg = h.index_select(0, src) * (dinv[src] * dinv[dst])[:, None]
        return torch.zeros_like(h).index_add_(0, dst, msg) + self.bias


class GCN(nn.Module):
    """GCN -> ReLU -> GCN -> ReLU -> readout over each graph's nodes -> linear (K logits)."""

    def __init__(self, config: GCNConfig):
        super().__init__()
        if config.readout not in READOUTS:
            raise ValueError(f"readout must be one of {tuple(READOUTS)}, got {config.readout!r}")
        self.readout = config.readout
        self.conv1 = GCNLayer(config.in_features, config.hidden)
        self.conv2 = GCNLayer(config.hidden, config.hidden)
        self.head = nn.Linear(READOUTS[config.readout] * config.hidden, config.n_classes)

    def forward(self, x, edge_index, batch_index, n_graphs: int) -> torch.Tensor:
        h = F.relu(self.conv1(x, edge_index))
        h = F.relu(self.conv2(h, edge_index))
        total = torch.zeros(n_graphs, h.shape[1], dtype=h.dtype).index_add_(0, batch_index, h)
        count = torch.bincount(batch_index, minlength=n_graphs).clamp(min=1)
        pooled = total / count[:, None].to(h.dtype)  # an empty graph pools to zeros
        if self.readout == "sum+mean":
            pooled = torch.cat([pooled, total], dim=1)
        return self.head(pooled)


def collate(maps: list[EgoMap]):
    """Batch maps as one block-diagonal graph -> (x (N, F) float32, edge_index (2, M) int64,
    batch_index (N,) int64 graph of each node, n_graphs)."""
    sizes = np.array([m.n_nodes for m in maps], np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    x = np.concatenate([m.x for m in maps]) if maps else np.zeros((0, N_FEATURES), np.float32)
    edges = [m.edge_index + o for m, o in zip(maps, offsets)]
    edge_index = np.concatenate(edges, axis=1) if edges else np.zeros((2, 0), np.int64)
    batch_index = np.repeat(np.arange(len(maps)), sizes)
    return (torch.from_numpy(np.ascontiguousarray(x, np.float32)),
            torch.from_numpy(edge_index.astype(np.int64)),
            torch.from_numpy(batch_index.astype(np.int64)), len(maps))


class PackedMaps:
    """Many maps' Â (as in ``GCNLayer``) as CSR arrays over all their nodes, numbered map by
    map: ``sizes`` (maps,) node counts, ``node_ptr`` (maps + 1,) each map's first node,
    ``adj`` (ptr (nodes + 1,) int64, cols int64 nodes, weights float32) and ``ax`` the same
    rows of Â X: cols the feature ids of those nodes, X being one-hot. Edges may repeat
    (they add up) but must stay inside their map."""

    def __init__(self, maps: list[EgoMap], in_features: int = N_FEATURES):
        self.sizes = sizes = np.array([m.n_nodes for m in maps], np.int64)
        self.node_ptr = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        n = int(self.node_ptr[-1])
        n_edges = np.array([m.edge_index.shape[1] for m in maps], np.int64)
        edges = (np.concatenate([m.edge_index for m in maps], axis=1).astype(np.int64)
                 if maps else np.zeros((2, 0), np.int64))
        if edges.size and ((edges < 0) | (edges >= np.repeat(sizes, n_edges))).any():
            raise ValueError("an edge_index points past its map's nodes")
        src, dst = edges + np.repeat(self.node_ptr[:-1], n_edges)
        keep = src != dst
        loop = np.arange(n)
        src, dst = np.concatenate([src[keep], loop]), np.concatenate([dst[keep], loop])
        dinv = 1.0 / np.sqrt(np.bincount(dst, minlength=n))   # >= 1 thanks to the self-loops
        a_hat = scipy.sparse.csr_matrix(((dinv[src] * dinv[dst]).astype(np.float32),
                                         (dst, src)), shape=(n, n))   # duplicates add up
        self.adj = (a_hat.indptr.astype(np.int64), a_hat.indices.astype(np.int64), a_hat.data)
        features = np.concatenate(
            [_feature_ids(np.concatenate([m.x for m in maps[i:i + PACK_CHUNK]]), in_features)
             for i in range(0, len(maps), PACK_CHUNK)] or [np.zeros(0, np.int64)])
        self.ax = (self.adj[0], features[self.adj[1]], self.adj[2])

    def __len__(self):
        return len(self.node_ptr) - 1

    def graph_ptr(self, idx: np.ndarray) -> np.ndarray:
        """(len(idx) + 1,) int64: the first node of each of maps ``idx`` in their batch."""
        ptr = np.zeros(len(idx) + 1, np.int64)
        np.cumsum(self.sizes[idx], out=ptr[1:])
        return ptr


def _feature_ids(x: np.ndarray, in_features: int) -> np.ndarray:
    """(n,) int64 the column of each row's 1 in one-hot rows x (n, in_features)."""
    ids = x.argmax(axis=1)
    if x.shape[1] != in_features or np.count_nonzero(x) != len(x) or (
            x[np.arange(len(x)), ids] != 1).any():
        raise ValueError(f"node features must be one-hot rows of width {in_features}")
    return ids


@njit(cache=True, error_model="numpy")   # numpy: x / 0 is inf, so loops vectorise
def _propagate_relu(maps, node_ptr, ptr, cols, weights, z, bias, node_cols, out):
    """out[i] = relu(bias + sum_k weights[k] z[cols[k]]) over the rows of maps ``maps``, i the
    batch node (maps' nodes in turn); node_cols: cols are nodes (renumbered to the batch's),
    else rows of z as they are (feature ids)."""
    h = out.shape[1]
    acc = np.empty(h, np.float32)
    i = 0
    for m in maps:
        shift = i - node_ptr[m] if node_cols else 0
        for u in range(node_ptr[m], node_ptr[m + 1]):
            for c in range(h):
                acc[c] = bias[c]
            for k in range(ptr[u], ptr[u + 1]):
                w, z_row = weights[k], z[cols[k] + shift]
                for c in range(h):
                    acc[c] += w * z_row[c]
            out_row = out[i]
            for c in range(h):
                out_row[c] = max(acc[c], np.float32(0.0))
            i += 1


@njit(cache=True, error_model="numpy")
def _propagate_relu_backward(maps, node_ptr, ptr, cols, weights, d_out, out, node_cols, d_z,
                             d_bias):
    """The backward of ``_propagate_relu`` given dL/d out: writes dL/dz to d_z and dL/d bias
    to d_bias (d_pre = d_out where out > 0; d_z[cols[k]] += weights[k] d_pre[i])."""
    h = out.shape[1]
    d = np.empty(h, np.float32)
    d_z[:] = 0.0
    d_bias[:] = 0.0
    i = 0
    for m in maps:
        shift = i - node_ptr[m] if node_cols else 0
        for u in range(node_ptr[m], node_ptr[m + 1]):
            d_row, out_row = d_out[i], out[i]
            for c in range(h):
                d[c] = d_row[c] if out_row[c] > 0 else np.float32(0.0)
                d_bias[c] += d[c]
            for k in range(ptr[u], ptr[u + 1]):
                w, d_z_row = weights[k], d_z[cols[k] + shift]
                for c in range(h):
                    d_z_row[c] += w * d[c]
            i += 1


@njit(cache=True, error_model="numpy")
def _readout(graph_ptr, h, sum_mean):
    """(G, H or 2H) each graph's mean of rows of h (zeros if it has none), then its sum."""
    n_graphs, width = len(graph_ptr) - 1, h.shape[1]
    pooled = np.zeros((n_graphs, 2 * width if sum_mean else width), np.float32)
    for g in range(n_graphs):
        for i in range(graph_ptr[g], graph_ptr[g + 1]):
            for c in range(width):
                pooled[g, c] += h[i, c]
        count = np.float32(max(graph_ptr[g + 1] - graph_ptr[g], 1))
        for c in range(width):
            if sum_mean:
                pooled[g, width + c] = pooled[g, c]
            pooled[g, c] /= count
    return pooled


@njit(cache=True, error_model="numpy")
def _readout_backward(graph_ptr, d_pooled, width):
    """(N, width) dL/dh of ``_readout`` given dL/d pooled."""
    d_h = np.empty((graph_ptr[-1], width), np.float32)
    sum_mean = d_pooled.shape[1] > width
    for g in range(len(graph_ptr) - 1):
        count = np.float32(max(graph_ptr[g + 1] - graph_ptr[g], 1))
        for i in range(graph_ptr[g], graph_ptr[g + 1]):
            for c in range(width):
                d = d_pooled[g, c] / count
                d_h[i, c] = d + d_pooled[g, width + c] if sum_mean else d
    return d_h


@njit(cache=True, error_model="numpy")
def _cross_entropy(logits, y, d_logits):
    """Mean cross-entropy of logits (B, K) at classes y; writes its gradient to d_logits and
    returns (loss, count of rows whose argmax is y)."""
    n, k = logits.shape
    loss, correct = 0.0, 0
    for r in range(n):
        top = logits[r].max()
        total = 0.0
        for c in range(k):
            d_logits[r, c] = math.exp(logits[r, c] - top)
            total += d_logits[r, c]
        loss += math.log(total) + top - logits[r, y[r]]
        correct += np.argmax(logits[r]) == y[r]
        for c in range(k):
            d_logits[r, c] /= total * n
        d_logits[r, y[r]] -= np.float32(1.0 / n)
    return loss / max(n, 1), correct


def _forward(params, packed: PackedMaps, idx: np.ndarray, sum_mean: bool):
    """The GCN on maps ``idx`` of ``packed``, params (w1, b1, w2, b2, w_head (K, P), b_head)
    -> (graph_ptr, h1, h2, pooled, logits), the intermediates the backward needs."""
    w1, b1, w2, b2, wh, bh = params
    graph_ptr = packed.graph_ptr(idx)
    h1 = np.empty((graph_ptr[-1], w1.shape[1]), np.float32)
    _propagate_relu(idx, packed.node_ptr, *packed.ax, w1, b1, False, h1)
    z = h1 @ w2
    h2 = np.empty_like(z)
    _propagate_relu(idx, packed.node_ptr, *packed.adj, z, b2, True, h2)
    pooled = _readout(graph_ptr, h2, sum_mean)
    logits = pooled @ wh.T
    logits += bh
    return graph_ptr, h1, h2, pooled, logits


def _backward(params, packed: PackedMaps, idx, forward, d_logits, grads):
    """Write dL/d params into grads (same shapes) from ``_forward``'s output and dL/d logits."""
    w1, b1, w2, b2, wh, bh = params
    g_w1, g_b1, g_w2, g_b2, g_wh, g_bh = grads
    graph_ptr, h1, h2, pooled, _ = forward
    np.matmul(d_logits.T, pooled, out=g_wh)
    np.sum(d_logits, axis=0, out=g_bh)
    d_h2 = _readout_backward(graph_ptr, d_logits @ wh, h2.shape[1])
    d_z = np.empty_like(h2)
    _propagate_relu_backward(idx, packed.node_ptr, *packed.adj, d_h2, h2, True, d_z, g_b2)
    np.matmul(h1.T, d_z, out=g_w2)
    _propagate_relu_backward(idx, packed.node_ptr, *packed.ax, d_z @ w2.T, h1, False, g_w1, g_b1)


@contextmanager
def _one_thread():
    """Run torch and BLAS on one thread, then restore. These graphs are tiny: on shared
    cores one thread trains faster than several (the threads wait on each other)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with threadpool_limits(1, user_api="blas"):
            yield
    finally:
        torch.set_num_threads(threads)


def _build(config: GCNConfig) -> GCN:
    """A freshly initialised model, seeded by config.seed, leaving torch's global RNG alone."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        return GCN(config)


@njit(cache=True, error_model="numpy")
def _adam_update(p, g, m, v, step_size, bias2_sqrt, beta1, beta2, eps):
    """torch.optim.Adam's update, in place on flat float32 arrays with float32 scalars:
    m += (1 - beta1) (g - m), v = beta2 v + (1 - beta2) g^2,
    p -= step_size m / (sqrt(v) / bias2_sqrt + eps)."""
    one = np.float32(1.0)
    for i in range(p.size):
        m[i] += (g[i] - m[i]) * (one - beta1)
        v[i] = v[i] * beta2 + (one - beta2) * g[i] * g[i]
        p[i] -= step_size * (m[i] / (np.sqrt(v[i]) / bias2_sqrt + eps))


class _Adam:
    """torch.optim.Adam (betas 0.9 and 0.999, eps 1e-8, no weight decay) of one flat float32
    array holding every parameter."""
    beta1, beta2, eps = 0.9, 0.999, 1e-8

    def __init__(self, size: int, lr: float):
        self.lr, self.steps = lr, 0
        self.m, self.v = np.zeros(size, np.float32), np.zeros(size, np.float32)

    def step(self, theta: np.ndarray, grad: np.ndarray):
        self.steps += 1
        f32 = np.float32
        _adam_update(theta, grad, self.m, self.v, f32(self.lr / (1 - self.beta1 ** self.steps)),
                     f32(math.sqrt(1 - self.beta2 ** self.steps)), f32(self.beta1),
                     f32(self.beta2), f32(self.eps))


def _views(flat: np.ndarray, shapes) -> list[np.ndarray]:
    """Consecutive views of ``flat`` shaped as ``shapes``."""
    ends = np.cumsum([math.prod(shape) for shape in shapes])
    return [flat[end - math.prod(shape):end].reshape(shape) for shape, end in zip(shapes, ends)]


def _train(maps, y, config: GCNConfig, progress: bool) -> GCN:
    """Adam on mean cross-entropy over batches of a seeded permutation per epoch, by
    ``_forward`` / ``_backward`` on views of one flat array of the parameters (and one of their
    gradients), copied into the model at the end."""
    model = _build(config)
    shapes = [p.shape for p in model.parameters()]
    theta = np.concatenate([p.detach().numpy().ravel() for p in model.parameters()])
    grad = np.zeros_like(theta)
    params, grads = _views(theta, shapes), _views(grad, shapes)
    adam = _Adam(theta.size, config.lr)
    packed = PackedMaps(maps, config.in_features)
    gen = torch.Generator().manual_seed(config.seed)
    n, bs, sum_mean = len(maps), config.batch_size, config.readout == "sum+mean"
    bar = tqdm(total=config.epochs * math.ceil(n / bs), desc="gcn", disable=not progress)
    with _one_thread():
        for epoch in range(config.epochs):
            perm = torch.randperm(n, generator=gen).numpy()
            correct = seen = 0
            for i in range(0, n, bs):
                idx = perm[i:i + bs]
                forward = _forward(params, packed, idx, sum_mean)
                d_logits = np.empty_like(forward[-1])
                loss, right = _cross_entropy(forward[-1], y[idx], d_logits)
                _backward(params, packed, idx, forward, d_logits, grads)
                adam.step(theta, grad)
                correct += right
                seen += len(idx)
                if progress:
                    bar.set_postfix(epoch=epoch, loss=f"{loss:.3f}",
                                    acc=f"{correct / seen:.3f}", refresh=False)
                    bar.update()
        with torch.no_grad():
            for p, trained in zip(model.parameters(), params):
                p.copy_(torch.from_numpy(trained))
    bar.close()
    return model.eval()


def train_gcn(maps: list[EgoMap], y, config: GCNConfig, progress: bool = True) -> "GCNClassifier":
    """Train a GCN with Adam and cross-entropy, deterministically from config.seed."""
    return GCNClassifier(config, progress=progress).fit(maps, y)


class GCNClassifier:
    """A trained GCN behind the classifier interface shared with HistogramClassifier.

    Scores are logits; an empty map scores every class 0 (a uniform ranking). ``extra`` is
    saved with the checkpoint (plain ints, floats, strings, lists, dicts).
    """

    def __init__(self, config: GCNConfig, progress: bool = True, extra: dict | None = None):
        self.config = config
        self.progress = progress
        self.extra = {} if extra is None else extra

    def fit(self, maps: list[EgoMap], y) -> "GCNClassifier":
        y = np.asarray(y, np.int64)
        if len(maps) != len(y):
            raise ValueError(f"{len(maps)} maps but {len(y)} labels")
        if len(y) and (y.min() < 0 or y.max() >= self.config.n_classes):
            raise ValueError(f"labels must be in 0..{self.config.n_classes - 1}")
        return self._set_model(_train(maps, y, self.config, self.progress))

    def _set_model(self, model: GCN) -> "GCNClassifier":
        self.model_ = model.eval()
        self._params = [p.detach().numpy().copy() for p in model.parameters()]
        w1, b1, w2, b2, wh, bh = self._params
        self._w = (w1, b1, w2, b2, np.ascontiguousarray(wh.T), bh)
        return self

    def scores(self, emap: EgoMap) -> np.ndarray:
        """(K,) float64 logits of one map: numpy on the small dense graph, the one-hot input
        layer read as rows of its weights (the same numbers as the product); a map whose
        node features are not one-hot rows of width in_features is refused."""
        w1, b1, w2, b2, wh, bh = self._w
        n = emap.n_nodes
        if n == 0:
            return np.zeros(self.config.n_classes)
        src, dst = emap.edge_index
        keep = src != dst
        a = np.bincount(dst[keep] * n + src[keep], minlength=n * n).reshape(n, n).astype(np.float32)
        a.flat[::n + 1] = 1.0
        dinv = 1.0 / np.sqrt(a.sum(axis=1))
        a *= dinv[:, None] * dinv[None, :]
        h = np.maximum(a @ w1[_feature_ids(emap.x, self.config.in_features)] + b1, 0.0)
        h = np.maximum(a @ (h @ w2) + b2, 0.0)
        pooled = h.mean(axis=0)
        if self.config.readout == "sum+mean":
            pooled = np.concatenate([pooled, h.sum(axis=0)])
        return (pooled @ wh + bh).astype(np.float64)

    def scores_batch(self, maps: list[EgoMap], chunk: int = 4096) -> np.ndarray:
        """(n, K) float64 logits of many maps through the packed forward, ``chunk`` at once."""
        out = np.zeros((len(maps), self.config.n_classes))
        sum_mean = self.config.readout == "sum+mean"
        with _one_thread():
            for i in range(0, len(maps), chunk):
                packed = PackedMaps(maps[i:i + chunk], self.config.in_features)
                out[i:i + chunk] = _forward(self._params, packed, np.arange(len(packed)),
                                            sum_mean)[-1]
        out[[m.n_nodes == 0 for m in maps]] = 0.0
        return out

    def save(self, path, provenance=None) -> str:
        """Write config, weights and ``extra`` as a checksummed artifact (egoloc.fileio) with
        ``provenance``; returns its checksum."""
        arrays = {f"state.{k}": v.detach().cpu().numpy()
                  for k, v in self.model_.state_dict().items()}
        return write_npz(path, KIND, FORMAT_VERSION,
                         {"model": asdict(self.config), "extra": self.extra,
                          **(provenance or {})}, arrays)

    @classmethod
    def load(cls, path, expect=None, rebuild="egoloc train") -> "GCNClassifier":
        """A classifier written by ``save``, verified (``expect``: provenance it must carry)."""
        remedy = f"rebuild it with `{rebuild}`"
        arrays, meta = read_npz(path, KIND, FORMAT_VERSION, remedy, expect)
        try:
            config = GCNConfig(**meta["config"]["model"])
            model = _build(config)
            model.load_state_dict({k.removeprefix("state."): torch.from_numpy(v)
                                   for k, v in arrays.items()})
            clf = cls(config, progress=False, extra=meta["config"]["extra"])._set_model(model)
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise ArtifactError(f"{path} holds an inconsistent GCN ({type(e).__name__}); "
                                f"{remedy}") from None
        clf.checksum_, clf.provenance_ = meta["checksum"], meta["config"]
        return clf
