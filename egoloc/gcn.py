"""GCN place classifier over egocentric topological maps (paper §3.2), plain torch.

Two GCN layers (Kipf & Welling; numerically torch_geometric's ``GCNConv`` defaults) with ReLU,
pooling over nodes, a linear head over the K place classes. Many maps batch as one
block-diagonal graph. ``GCNClassifier.scores`` is a numpy fast path for single views.
"""
import math
from contextlib import contextmanager
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm.auto import tqdm

from egoloc.fileio import ArtifactError, read_npz, write_npz
from egoloc.scene_graph import N_FEATURES, EgoMap

FORMAT_VERSION = 2   # 2: a checksummed egoloc.fileio artifact (was torch.save)
KIND = "classifier/gcn"
READOUTS = {"mean": 1, "sum+mean": 2}  # readout -> pooled width in units of hidden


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


@contextmanager
def _one_thread():
    """Run torch on one thread, then restore. These graphs are tiny: on 2 shared cores one
    thread trains 10-70x faster than two (OpenMP threads wait on each other)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _build(config: GCNConfig) -> GCN:
    """A freshly initialised model, seeded by config.seed, leaving torch's global RNG alone."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        return GCN(config)


def _train(maps, y, config: GCNConfig, progress: bool) -> GCN:
    model = _build(config).train()
    y = torch.as_tensor(np.asarray(y, np.int64))
    gen = torch.Generator().manual_seed(config.seed)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    n, bs = len(maps), config.batch_size
    bar = tqdm(total=config.epochs * math.ceil(n / bs), desc="gcn", disable=not progress)
    with _one_thread():
        for epoch in range(config.epochs):
            perm = torch.randperm(n, generator=gen)
            correct = seen = 0
            for i in range(0, n, bs):
                idx = perm[i:i + bs]
                logits = model(*collate([maps[j] for j in idx.tolist()]))
                loss = F.cross_entropy(logits, y[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
                correct += int((logits.argmax(1) == y[idx]).sum())
                seen += len(idx)
                bar.set_postfix(epoch=epoch, loss=f"{loss.item():.3f}",
                                acc=f"{correct / seen:.3f}", refresh=False)
                bar.update()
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
        sd = {k: v.detach().numpy().copy() for k, v in model.state_dict().items()}
        self._w = (sd["conv1.weight"], sd["conv1.bias"], sd["conv2.weight"], sd["conv2.bias"],
                   np.ascontiguousarray(sd["head.weight"].T), sd["head.bias"])
        return self

    def scores(self, emap: EgoMap) -> np.ndarray:
        """(K,) float64 logits of one map: numpy on the small dense graph (~0.05 ms)."""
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
        h = np.maximum(a @ (emap.x @ w1) + b1, 0.0)
        h = np.maximum(a @ (h @ w2) + b2, 0.0)
        pooled = h.mean(axis=0)
        if self.config.readout == "sum+mean":
            pooled = np.concatenate([pooled, h.sum(axis=0)])
        return (pooled @ wh + bh).astype(np.float64)

    def scores_batch(self, maps: list[EgoMap], chunk: int = 4096) -> np.ndarray:
        """(n, K) float64 logits of many maps through the batched torch forward."""
        out = np.zeros((len(maps), self.config.n_classes))
        with torch.no_grad(), _one_thread():
            for i in range(0, len(maps), chunk):
                out[i:i + chunk] = self.model_(*collate(maps[i:i + chunk])).double().numpy()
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

