"""Semantic-histogram baseline (Guo et al. 2021, as the paper's §4 adapts it).

A map's descriptor counts every 2-hop walk node -> child -> grandchild by its label triple
(D^3 = 1000 bins, the grandchild may be the node itself), L2-normalised. Two classifiers read
it (docs/design/classifiers.md):

- ``logistic`` (the default, the strongest on validation views): multinomial logistic
  regression over the Hellinger features (square roots of the L1-normalised counts); a view's
  scores are its logits.
- ``nearest``: per class, the best cosine similarity of the view to the class's training
  views (1-NN). Its scores are exact, found by branch and bound over each class's distinct
  training descriptors u. With P the leading principal directions of the training set,
  q . u = P'q . P'u + q_perp . u_perp <= P'q . P'u + |q_perp| |u_perp|. The bound over the
  first NEAR directions is computed for every descriptor (one pass over a (NEAR, pairs)
  array). A descriptor whose bound reaches its class's best so far gets the bound over
  N_COMPONENTS directions, and only one whose second bound still does is read in full
  (docs/design/speed-histogram.md).
"""
import numpy as np
import scipy.sparse
from numba import njit

from egoloc import streams
from egoloc.fileio import ArtifactError, read_npz, write_npz
from egoloc.scene_graph import N_LABELS, EgoMap

FORMAT_VERSION = 4   # 2: a checksummed egoloc.fileio artifact; 3: method, C, logistic weights;
#                      4: the same arrays, bumped so that models fit by SAGA from SGD_FROM
#                      views on are refit (by minibatch SGD), not reused
KIND = "classifier/histogram"
N_BINS = N_LABELS ** 3
NO_VIEWS = -1.0  # score of a class without training views: at or below any cosine
NEAR = 32           # principal directions of the first bound
N_COMPONENTS = 96   # principal directions of the second bound
MARGIN = 1e-4       # slack of the bounds for their float32 rounding (at most ~1e-5)
BASIS_SAMPLE = 8192 # descriptors, evenly spaced, whose Gram matrix gives P
METHODS = ("logistic", "nearest")
DEFAULT_METHOD = "logistic"   # what ``egoloc train`` and Table 1 fit
SGD_FROM = 20_000   # training views from which the logistic fit is SGD (below: SAGA)
SAGA_EPOCHS = 20    # SAGA's budget (docs/design/classifiers.md)
FIT_EPOCHS = 20     # SGD's budget: epochs, FIT_BATCH views a step
FIT_BATCH = 512     # views a step
FIT_LR = 100.0      # the first step's rate, on features of unit norm
FIT_MOMENTUM = np.float32(0.9)
DIVERGED = 1.1      # an epoch's mean loss above this many times the start's: the fit diverged
UNSEEN = -1e9       # intercept of a class without training views: below any logit


@njit(cache=True)
def _walk_counts(src, dst, lab, n):
    """(1000,) float32 counts of the 2-hop walks v -> c -> g, bin l(v)*100 + l(c)*10 + l(g)."""
    into = np.zeros((n, N_LABELS), np.int64)   # into[c, a]: edges a-labelled node -> c
    out = np.zeros((n, N_LABELS), np.int64)    # out[c, d]: edges c -> d-labelled node
    for e in range(len(src)):
        into[dst[e], lab[src[e]]] += 1
        out[src[e], lab[dst[e]]] += 1
    h = np.zeros(N_BINS, np.float32)
    for c in range(n):
        for a in range(N_LABELS):
            if into[c, a]:
                first = (a * N_LABELS + lab[c]) * N_LABELS
                for d in range(N_LABELS):
                    h[first + d] += into[c, a] * out[c, d]
    return h


def descriptor(emap: EgoMap) -> np.ndarray:
    """(1000,) float32 L2-normalised counts of 2-hop walks, bin = l(v)*100 + l(c)*10 + l(g)."""
    src, dst = emap.edge_index
    h = _walk_counts(src, dst, emap.node_labels, emap.n_nodes)
    norm = np.linalg.norm(h)
    return h / norm if norm > 0 else h


def _descriptors(maps) -> np.ndarray:
    """(n, 1000) float32 descriptors of maps."""
    return np.stack([descriptor(m) for m in maps]) if maps else np.zeros((0, N_BINS), np.float32)


def _distinct_pairs(desc, y):
    """The distinct (class, descriptor) pairs of a training set, in class order: for each, a
    training view that has it, its class, and its number of training views."""
    rows = np.ascontiguousarray(desc).view(np.dtype((np.void, 4 * N_BINS))).ravel()
    _, first, which = np.unique(rows, return_index=True, return_inverse=True)
    n_distinct = max(len(first), 1)
    pairs, count = np.unique(y * n_distinct + which.ravel(), return_counts=True)
    return first[pairs % n_distinct], pairs // n_distinct, count


def _pairs(desc, y, n_classes):
    """The distinct (class, descriptor) pairs of a training set, in class order: class_ptr
    (K + 1,) (class c's pairs: class_ptr[c]:class_ptr[c + 1]) and their descriptors as CSR
    rows (ptr, bins uint16, vals float32)."""
    source, classes, _ = _distinct_pairs(desc, y)
    class_ptr = np.searchsorted(classes, np.arange(n_classes + 1))
    row_of, bin_of = np.nonzero(desc)
    row_ptr = np.searchsorted(row_of, np.arange(len(desc) + 1))
    length = np.diff(row_ptr)[source]
    ptr = np.concatenate([[0], np.cumsum(length)])
    take = np.repeat(row_ptr[source] - ptr[:-1], length) + np.arange(ptr[-1])
    return (class_ptr.astype(np.int64), ptr.astype(np.int64), bin_of[take].astype(np.uint16),
            desc[row_of[take], bin_of[take]])


def _basis(u) -> np.ndarray:
    """(1000, N_COMPONENTS) float64 orthonormal columns: the leading eigenvectors of the Gram
    matrix of at most BASIS_SAMPLE rows of the sparse descriptors u. Any orthonormal basis
    keeps the scores exact; one that fits the descriptors makes the bounds tight."""
    pick = np.linspace(0, u.shape[0] - 1, min(u.shape[0], BASIS_SAMPLE)).round()
    sample = u[pick.astype(np.int64)].astype(np.float64)
    _, vectors = np.linalg.eigh((sample.T @ sample).toarray())
    return np.ascontiguousarray(vectors[:, ::-1][:, :N_COMPONENTS])


@njit(cache=True)
def _dot(q, ptr, bins, vals, j):
    """q . u_j of a dense float64 query and the descriptor of pair j (CSR ptr, bins, vals)."""
    s = 0.0
    for p in range(ptr[j], ptr[j + 1]):
        s += q[bins[p]] * vals[p]
    return s


@njit(cache=True)
def _touch(rows, ptr, bins, vals):
    """Read the descriptors of pairs ``rows`` a cache line at a time, the loads independent
    of each other, so that their memory latencies overlap before _dot reads them in full;
    returns a sum so that the reads are kept."""
    s = 0.0
    for j in rows:
        for p in range(ptr[j], ptr[j + 1], 16):
            s += vals[p] + bins[p]
    return s


@njit(cache=True, fastmath=True)
def _project(q, basis, n_near, proj):
    """proj = P'q (float64) of a dense query; returns (|q|^2, |q_perp| off the first n_near
    directions, |q_perp| off all)."""
    proj[:] = 0.0
    for b in range(N_BINS):
        if q[b] != 0.0:
            proj += q[b] * basis[b]
    norm2 = np.sum(q * q)
    return (norm2, np.sqrt(max(norm2 - np.sum(proj[:n_near] ** 2), 0.0)),
            np.sqrt(max(norm2 - np.sum(proj ** 2), 0.0)))


@njit(cache=True, fastmath=True)
def _best_per_class(desc, basis, near, far, res_near, res_all, class_ptr, ptr, bins, vals,
                    out):
    """out[i, c]: the best desc[i] . u over class c's distinct descriptors u (NO_VIEWS if
    none; 0 for every class if desc[i] is empty). The pairs j (``_pairs``) are the columns of
    near (NEAR, pairs) and the rows of far, res_near, res_all and the CSR (ptr, bins, vals):
    near and far hold P'u over the first NEAR and the further directions of basis P, res_near
    and res_all the norms of u off the first NEAR and off all of them. A class starts from
    its pair of largest near-direction product. Returns the sum of _touch."""
    n_near, n_pairs = near.shape
    n_classes = len(class_ptr) - 1
    q, proj = np.zeros(N_BINS), np.empty(basis.shape[1])
    approx = np.empty(n_pairs, np.float32)   # P'q . P'u over the NEAR directions
    upper = np.empty(n_pairs, np.float32)    # the first bound
    top = np.empty(n_classes, np.int64)      # the starting pair of each class with pairs
    best = np.empty(n_classes)
    alive = np.empty(n_pairs + 1, np.int64)  # pairs whose first bound reaches their best
    need = np.empty(n_pairs + 1, np.int64)   # those whose second bound does too
    need_bound = np.empty(n_pairs + 1)
    kept = 0.0
    for i in range(len(desc)):
        q[:] = desc[i]
        norm2, q_res_near, q_res_all = _project(q, basis, n_near, proj)
        if norm2 == 0.0:
            out[i] = 0.0   # an empty view ranks every class equally
            continue
        q_near, q_far = proj[:n_near].astype(np.float32), proj[n_near:].astype(np.float32)
        approx[:] = 0.0
        for k in range(n_near):
            for j in range(n_pairs):
                approx[j] += q_near[k] * near[k, j]
        upper[:] = approx + np.float32(q_res_near) * res_near
        n_top = 0
        for c in range(n_classes):
            if class_ptr[c] < class_ptr[c + 1]:
                top[n_top] = class_ptr[c] + np.argmax(approx[class_ptr[c]:class_ptr[c + 1]])
                n_top += 1
        kept += _touch(top[:n_top], ptr, bins, vals)
        n_top = 0
        for c in range(n_classes):
            best[c] = NO_VIEWS
            if class_ptr[c] < class_ptr[c + 1]:
                best[c] = _dot(q, ptr, bins, vals, top[n_top])
                n_top += 1
        n_alive = n_top = 0    # branch-free passes, so that their memory reads overlap
        for c in range(n_classes):
            if class_ptr[c] < class_ptr[c + 1]:
                floor = best[c] - MARGIN
                for j in range(class_ptr[c], class_ptr[c + 1]):
                    alive[n_alive] = j
                    n_alive += (upper[j] >= floor) & (j != top[n_top])
                n_top += 1
        n_need = c = 0
        for t in range(n_alive):
            j = alive[t]
            while j >= class_ptr[c + 1]:
                c += 1
            bound = approx[j] + q_res_all * res_all[j]
            for k in range(len(q_far)):
                bound += q_far[k] * far[j, k]
            need[n_need], need_bound[n_need] = j, bound
            n_need += bound >= best[c] - MARGIN
        kept += _touch(need[:n_need], ptr, bins, vals)
        c = 0
        for t in range(n_need):
            while need[t] >= class_ptr[c + 1]:
                c += 1
            if need_bound[t] >= best[c] - MARGIN:
                best[c] = max(best[c], _dot(q, ptr, bins, vals, need[t]))
        out[i] = best
    return kept


def _logistic(desc, y, n_classes, c, seed=0, solver=None, epochs=FIT_EPOCHS,
              batch=FIT_BATCH):
    """(coef (K, 1000), intercept (K,), rate) of scikit-learn's multinomial logistic
    regression objective (C times the summed cross-entropy plus half the squared weights) on
    the Hellinger features of training descriptors desc, fit by ``solver``: "saga",
    scikit-learn's SAGA (SAGA_EPOCHS epochs, seeded; each distinct (descriptor, class) once
    with its count as weight, the same objective; with two classes scikit-learn's binary
    model), or "sgd", ``_sgd_fit`` (``epochs`` of ``batch`` views; ``rate``: the first rate
    of the fit it kept, None for SAGA); both are budgets, not convergence. None (the
    default): SAGA below SGD_FROM training views, SGD from there
    (docs/design/classifiers.md). Classes without training views get weights 0 and
    intercept UNSEEN."""
    if solver not in (None, "saga", "sgd"):
        raise ValueError(f"solver must be 'saga', 'sgd' or None, got {solver!r}")
    coef, intercept = np.zeros((n_classes, N_BINS), np.float32), np.full(n_classes, UNSEEN)
    seen = np.unique(y)
    if len(seen) < 2:      # nothing to tell apart: the seen class, or none, ranks first
        intercept[seen] = 0.0
        return coef, intercept, None
    if solver == "saga" or solver is None and len(y) < SGD_FROM:
        coef[seen], intercept[seen] = _saga(desc, y, c, seed)
        return coef, intercept, None
    live = np.flatnonzero(desc.any(axis=0))
    x = np.ascontiguousarray(hellinger(desc[:, live]))   # the dropped bins are 0 in every row
    w, b, rate = _sgd_fit(x, np.searchsorted(seen, y), len(seen), c, seed, epochs, batch)
    coef[np.ix_(seen, live)], intercept[seen] = w.T, b
    return coef, intercept, rate


def _saga(desc, y, c, seed):
    """(coef (k, 1000), intercept (k,)) over the k classes of y by scikit-learn's SAGA,
    SAGA_EPOCHS epochs, on distinct (descriptor, class) pairs weighted by their counts."""
    import warnings
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.linear_model import LogisticRegression
    source, classes, count = _distinct_pairs(desc, y)
    model = LogisticRegression(C=c, solver="saga", max_iter=SAGA_EPOCHS, random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model.fit(scipy.sparse.csr_matrix(hellinger(desc[source])), classes,
                  sample_weight=count)
    if len(model.classes_) == 2:    # scikit-learn's binary model: one row, for classes_[1]
        return (np.stack([np.zeros(N_BINS), model.coef_[0]]),
                np.array([0.0, model.intercept_[0]]))
    return model.coef_, model.intercept_


def _sgd_fit(x, target, k, c, seed, epochs=FIT_EPOCHS, batch=FIT_BATCH):
    """(w, b, rate): ``_sgd`` from the rate FIT_LR; a fit that diverges starts again at a
    tenth of the rate (at most five times), with a warning; ``rate``: the one it kept."""
    import warnings
    for rate in FIT_LR / 10.0 ** np.arange(6):
        fit = _sgd(x, target, k, c, seed, rate, epochs, batch)
        if fit is not None:
            if rate < FIT_LR:
                warnings.warn(f"the histogram's logistic fit diverged from rate {FIT_LR:g}; "
                              f"kept the fit from rate {rate:g}", RuntimeWarning)
            return (*fit, rate)
    raise ValueError(f"the logistic fit diverged from every rate down to {rate:g}")


def _sgd(x, target, k, c, seed, first_rate, epochs=FIT_EPOCHS, batch=FIT_BATCH):
    """(w (bins, k), b (k,)) float32 minimising the mean cross-entropy of softmax(x w + b)
    against ``target`` plus |w|^2 / (2 c n) by minibatch SGD: every row of x once an epoch in
    an order from the ``histogram_fit`` stream of ``seed``, ``batch`` rows a step, Nesterov
    momentum FIT_MOMENTUM, the rate falling linearly from ``first_rate`` to 0 over ``epochs``
    epochs (a budget, not convergence). None when it diverges: an epoch's mean batch loss not
    finite or above DIVERGED times its start, log k (the loss of zero weights; the first
    steps may overshoot for a while)."""
    from threadpoolctl import threadpool_limits
    n = len(target)
    w, b = np.zeros((x.shape[1], k), np.float32), np.zeros(k, np.float32)
    w_velocity, b_velocity = np.zeros_like(w), np.zeros_like(b)
    steps = epochs * -(-n // batch)
    decay = np.float32(1.0 / (c * n))
    rng = streams.generator(seed, "histogram_fit")
    step = 0
    with threadpool_limits(1, user_api="blas"):   # one core; a second thread only waits
        for _ in range(epochs):
            order, losses = rng.permutation(n), []
            for start in range(0, n, batch):
                rows = order[start:start + batch]
                xb, right = x[rows], (np.arange(len(rows)), target[rows])
                z = xb @ w + b
                z -= z.max(axis=1, keepdims=True)
                p = np.exp(z)
                total = p.sum(axis=1)
                losses.append(np.mean(np.log(total) - z[right]))
                p /= total[:, None]
                p[right] -= 1.0                # each row's d(cross-entropy)/dz
                p /= np.float32(len(rows))     # the batch mean's
                w_grad, b_grad = xb.T @ p + decay * w, p.sum(axis=0)
                rate = np.float32(first_rate * (1.0 - step / steps))
                for value, velocity, grad in ((w, w_velocity, w_grad), (b, b_velocity, b_grad)):
                    velocity *= FIT_MOMENTUM
                    velocity += grad
                    value -= rate * (grad + FIT_MOMENTUM * velocity)
                step += 1
            if not np.mean(losses) <= DIVERGED * np.log(k):    # NaN too
                return None
    return w, b


def hellinger(desc) -> np.ndarray:
    """(n, 1000) float32 square roots of the L1-normalised descriptors (unit L2 norm; their
    dot product is the Bhattacharyya coefficient of the walk distributions)."""
    total = desc.sum(axis=1, keepdims=True)
    return np.sqrt(desc / np.where(total > 0, total, 1.0)).astype(np.float32)


class HistogramClassifier:
    """Place classifier over semantic histograms. ``method="logistic"`` (the default, chosen
    on validation views, docs/design/classifiers.md): multinomial logistic regression over
    the Hellinger features (``hellinger``) with inverse regularisation ``C``; a view's scores
    are its logits. ``method="nearest"``: per class, the best cosine similarity of the view
    to the class's training descriptors (1-NN, exact: ``_best_per_class``).

    Either way an empty view (no 2-hop walk) scores every class 0, and a class without
    training views scores below every class with some."""

    def __init__(self, n_classes: int, method: str = DEFAULT_METHOD, C: float = 100.0):
        if method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
        self.n_classes, self.method, self.C = n_classes, method, float(C)

    def fit(self, maps: list[EgoMap], y: np.ndarray, seed: int = 0) -> "HistogramClassifier":
        """Learn from maps and their class ids y (``seed``: the logistic fit's shuffles)."""
        y = np.asarray(y, np.int64)
        if len(maps) != len(y):
            raise ValueError(f"{len(maps)} maps but {len(y)} labels")
        if len(y) and (y.min() < 0 or y.max() >= self.n_classes):
            raise ValueError(f"labels must be in 0..{self.n_classes - 1}")
        desc = _descriptors(maps)
        if self.method == "nearest":
            return self._set(desc, y)
        coef, intercept, self.fit_rate_ = _logistic(desc, y, self.n_classes, self.C, seed)
        return self._set_linear(coef, intercept)

    def _set_linear(self, coef, intercept):
        """Keep the logistic model: coef_ (K, 1000) float32 and intercept_ (K,) float64."""
        coef, intercept = np.asarray(coef, np.float32), np.asarray(intercept, np.float64)
        if coef.shape != (self.n_classes, N_BINS) or intercept.shape != (self.n_classes,):
            raise ValueError(f"a logistic model is ({self.n_classes}, {N_BINS}) weights and "
                             f"{self.n_classes} intercepts")
        self.coef_, self.intercept_ = coef, intercept
        return self

    def _set(self, desc, y):
        """Keep the 1-NN training set (train_desc_ (n, 1000) float32, train_y_) and index it
        (``_best_per_class``): the (class, descriptor) pairs, the basis P, the pairs'
        projections and their norms off P."""
        desc, y = np.asarray(desc, np.float32), np.asarray(y, np.int64)
        if desc.ndim != 2 or desc.shape[1] != N_BINS or y.shape != (len(desc),) or (
                len(y) and (y.min() < 0 or y.max() >= self.n_classes)):
            raise ValueError(f"descriptors must be (n, {N_BINS}) with n labels in "
                             f"0..{self.n_classes - 1}")
        self.train_desc_, self.train_y_ = desc, y
        self._class_ptr, self._ptr, self._bins, self._vals = _pairs(desc, y, self.n_classes)
        u = scipy.sparse.csr_matrix((self._vals, self._bins.astype(np.int32), self._ptr),
                                    shape=(len(self._ptr) - 1, N_BINS))
        self._basis = _basis(u)
        proj = np.asarray(u @ self._basis)
        norm2 = np.asarray(u.multiply(u).sum(axis=1), np.float64)
        left = norm2 - np.cumsum(proj ** 2, axis=1)[:, [NEAR - 1, N_COMPONENTS - 1]]
        self._res_near, self._res_all = np.sqrt(np.maximum(left, 0.0)).T.astype(np.float32)
        self._near = np.ascontiguousarray(proj[:, :NEAR].T, np.float32)
        self._far = np.ascontiguousarray(proj[:, NEAR:], np.float32)
        return self

    def scores(self, emap: EgoMap) -> np.ndarray:
        """(K,) float64 scores of one map (logits, or best cosines for ``nearest``)."""
        return self._scores(descriptor(emap)[None])[0]

    def scores_batch(self, maps: list[EgoMap]) -> np.ndarray:
        """(n, K) float64 scores of many maps."""
        return self._scores(_descriptors(maps))

    def _scores(self, desc):
        if self.method == "nearest":
            out = np.empty((len(desc), self.n_classes))
            _best_per_class(desc, self._basis, self._near, self._far, self._res_near,
                            self._res_all, self._class_ptr, self._ptr, self._bins, self._vals,
                            out)
            return out
        x = hellinger(desc)
        live = np.flatnonzero(x.any(axis=0))        # the bins these views use
        out = (x[:, live] @ self.coef_[:, live].T).astype(np.float64) + self.intercept_
        out[~x.any(axis=1)] = 0.0
        return out

    def save(self, path, provenance=None) -> str:
        """Write the model (logistic: coef, intercept; nearest: the training descriptors and
        labels) as a checksummed artifact (egoloc.fileio) with ``provenance``; returns its
        checksum."""
        arrays = ({"coef": self.coef_, "intercept": self.intercept_} if self.method == "logistic"
                  else {"train_desc": self.train_desc_, "train_y": self.train_y_})
        return write_npz(path, KIND, FORMAT_VERSION,
                         {"n_classes": self.n_classes, "method": self.method, "C": self.C,
                          **(provenance or {})}, arrays)

    @classmethod
    def load(cls, path, expect=None, rebuild="egoloc train") -> "HistogramClassifier":
        """A classifier written by ``save``, verified (``expect``: provenance it must carry)."""
        remedy = f"rebuild it with `{rebuild}`"
        arrays, meta = read_npz(path, KIND, FORMAT_VERSION, remedy, expect)
        try:
            config = meta["config"]
            clf = cls(int(config["n_classes"]), config["method"], float(config["C"]))
            if clf.method == "logistic":
                clf._set_linear(arrays["coef"], arrays["intercept"])
            else:
                clf._set(arrays["train_desc"], arrays["train_y"])
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise ArtifactError(f"{path} holds an inconsistent histogram model ({e}); "
                                f"{remedy}") from None
        clf.checksum_, clf.provenance_ = meta["checksum"], meta["config"]
        return clf
