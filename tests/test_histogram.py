import numpy as np
import pytest

from egoloc.histogram import METHODS, UNSEEN, HistogramClassifier, descriptor, hellinger
from egoloc.scene_graph import EgoMap, parse


def label_map(labels, edges):
    """A map whose node i has label labels[i] (size 0, location 0)."""
    return EgoMap.from_features(np.asarray(labels) * 27, edges)


def test_path_of_three_distinct_labels():
    # path 0-1-2, labels 1-2-3; 2-hop walks: 0>1>0 0>1>2 1>0>1 1>2>1 2>1>0 2>1>2
    h = descriptor(label_map([1, 2, 3], [(0, 1), (1, 2)]))
    expected = np.zeros(1000)
    expected[[121, 123, 212, 232, 321, 323]] = 1 / np.sqrt(6)
    assert h.dtype == np.float32 and h.shape == (1000,)
    np.testing.assert_allclose(h, expected, atol=1e-7)


def test_path_with_repeated_labels():
    # labels 3-5-3: walks via the middle node give (3,5,3) four times, via the ends (5,3,5) twice
    h = descriptor(label_map([3, 5, 3], [(0, 1), (1, 2)]))
    expected = np.zeros(1000)
    expected[353], expected[535] = 4 / np.sqrt(20), 2 / np.sqrt(20)
    np.testing.assert_allclose(h, expected, atol=1e-7)


def test_random_graph_against_walk_loops():
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 10, 12)
    pairs = [(i, j) for i in range(12) for j in range(i + 1, 12) if rng.random() < 0.3]
    m = label_map(labels, pairs)
    nbrs = [[] for _ in range(12)]
    for s, d in m.edge_index.T:
        nbrs[s].append(d)
    counts = np.zeros(1000)
    for v in range(12):
        for c in nbrs[v]:
            for g in nbrs[c]:
                counts[labels[v] * 100 + labels[c] * 10 + labels[g]] += 1
    np.testing.assert_allclose(descriptor(m), counts / np.linalg.norm(counts), atol=1e-6)


def test_scores_best_cosine_per_class():
    a = label_map([1, 2, 3], [(0, 1), (1, 2)])
    b = label_map([3, 5, 3], [(0, 1), (1, 2)])
    c = label_map([1, 2], [(0, 1)])          # walks (1,2,1) and (2,1,2)
    clf = HistogramClassifier(4, "nearest").fit([a, b, c], [2, 0, 2])
    s = clf.scores(c)
    # cos(c, a) = 2 / (sqrt 2 sqrt 6) = 1/sqrt 3; cos(c, c) = 1; cos(c, b) = 0; class 1, 3 empty
    np.testing.assert_allclose(s, [0.0, -1.0, 1.0, -1.0], atol=1e-6)
    np.testing.assert_allclose(clf.scores(a), [0.0, -1.0, 1.0, -1.0], atol=1e-6)
    assert clf.scores(a).dtype == np.float64
    np.testing.assert_allclose(clf.scores_batch([a, b, c]),
                               np.stack([clf.scores(m) for m in (a, b, c)]))
    assert clf.train_desc_.shape == (3, 1000) and clf.train_y_.tolist() == [2, 0, 2]
    lone = HistogramClassifier(4, "nearest").fit([a], [1])
    np.testing.assert_allclose(lone.scores(c)[1], 1 / np.sqrt(3), atol=1e-6)


@pytest.mark.parametrize("method", METHODS)
def test_empty_map_and_lone_node_rank_uniformly(method):
    a = label_map([1, 2, 3], [(0, 1), (1, 2)])
    b = label_map([3, 5, 3], [(0, 1), (1, 2)])
    clf = HistogramClassifier(3, method).fit([a, b], [1, 2])
    empty = parse(np.zeros((16, 16), np.uint8))   # one 256-px wall region, no edges
    assert empty.n_nodes == 1 and not descriptor(empty).any()
    for m in (empty, label_map([], [])):
        assert clf.scores(m).tolist() == [0.0, 0.0, 0.0]
        assert clf.scores_batch([a, m])[1].tolist() == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("method", METHODS)
def test_save_load_round_trip(tmp_path, method):
    a = label_map([1, 2, 3], [(0, 1), (1, 2)])
    b = label_map([3, 5, 3], [(0, 1), (1, 2)])
    clf = HistogramClassifier(3, method, C=7.0).fit([a, b], [2, 0])
    clf.save(tmp_path / "hist.npz")
    back = HistogramClassifier.load(tmp_path / "hist.npz")
    assert (back.n_classes, back.method, back.C) == (3, method, 7.0)
    np.testing.assert_array_equal(back.scores_batch([a, b]), clf.scores_batch([a, b]))


def test_rejects_bad_labels_and_methods():
    with pytest.raises(ValueError, match="0..2"):
        HistogramClassifier(3).fit([label_map([1], [])], [3])
    with pytest.raises(ValueError, match="logistic, nearest"):
        HistogramClassifier(3, "knn")


@pytest.mark.parametrize("method", METHODS)
def test_learns_synthetic_places(synthetic_places, method):
    maps, y = synthetic_places
    clf = HistogramClassifier(6, method).fit(maps[:200], y[:200])
    acc = np.mean(clf.scores_batch(maps[200:]).argmax(axis=1) == y[200:])
    assert acc > 0.8, acc  # chance is 1/6


def test_sparse_single_view_path_equals_dense_batch():
    rng = np.random.default_rng(8)
    maps = []
    for _ in range(300):
        n = int(rng.integers(1, 8))
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n) if rng.random() < 0.4]
        maps.append(label_map(rng.integers(0, 10, n).tolist(), pairs))
    clf = HistogramClassifier(20, "nearest").fit(maps[:200], rng.integers(0, 20, 200))
    single = np.stack([clf.scores(m) for m in maps[200:]])
    np.testing.assert_allclose(single, clf.scores_batch(maps[200:]), atol=1e-6)


def dense_reference(clf, maps):
    """(n, K) the plain definition: per class, the largest float64 cosine of the view with
    the class's training descriptors; NO_VIEWS for a class without any; 0 for an empty view."""
    q = np.stack([descriptor(m) for m in maps]).astype(np.float64)
    sim = q @ clf.train_desc_.astype(np.float64).T
    ref = np.full((len(maps), clf.n_classes), -1.0)
    for c in np.unique(clf.train_y_):
        ref[:, c] = sim[:, clf.train_y_ == c].max(axis=1)
    ref[~q.any(axis=1)] = 0.0
    return ref


def assert_same_scores(got, ref, tol=1e-6):
    """Equal at float32 tolerance, and every two classes whose reference scores differ by
    more than the tolerance in the same order."""
    np.testing.assert_allclose(got, ref, rtol=0, atol=tol)
    apart = np.abs(ref[:, :, None] - ref[:, None, :]) > 2 * tol
    assert np.array_equal((got[:, :, None] > got[:, None, :])[apart],
                          (ref[:, :, None] > ref[:, None, :])[apart])


def perceived(ws, n, seed):
    """n perceived views of ws at random free poses (seed), with the default noise."""
    from egoloc.workspace import SegmentationNoise
    poses = ws.sample_free_poses(n, np.random.default_rng(seed))
    views, ids = ws.render_many(poses, True)
    noise, rng = SegmentationNoise(), np.random.default_rng(seed + 1)
    return [parse(noise(v, rng, i)) for v, i in zip(views, ids)], poses


@pytest.fixture(scope="module")
def perceived_ws806(presets):
    """A 1-NN histogram classifier of ws806 fit on 3,000 perceived views (about 9 per class,
    so that most descriptors are pruned), and 300 other perceived views."""
    from egoloc.places import GridPlaces
    ws = presets["ws806"]
    places = GridPlaces(ws)
    maps, poses = perceived(ws, 3000, 0)
    clf = HistogramClassifier(places.n_classes, "nearest").fit(maps, places.classify(poses))
    return clf, perceived(ws, 300, 5)[0]


def test_scores_equal_dense_cosine_on_real_maps(perceived_ws806):
    clf, queries = perceived_ws806
    ref = dense_reference(clf, queries)
    assert_same_scores(clf.scores_batch(queries), ref)
    assert_same_scores(np.stack([clf.scores(m) for m in queries]), ref)
    coarse = HistogramClassifier(10, "nearest")._set(clf.train_desc_, clf.train_y_ % 10)
    assert_same_scores(coarse.scores_batch(queries), dense_reference(coarse, queries))
    own = clf._scores(clf.train_desc_[:300])[np.arange(300), clf.train_y_[:300]]
    np.testing.assert_allclose(own[clf.train_desc_[:300].any(axis=1)], 1.0, atol=1e-6)


def test_duplicate_descriptors_tie_exactly(perceived_ws806):
    """A descriptor shared by two classes gives both the same score, bit for bit (the
    reciprocal ranks treat exact ties apart), and repeated views change nothing."""
    clf, queries = perceived_ws806
    desc, y = clf.train_desc_, clf.train_y_
    twice = HistogramClassifier(clf.n_classes, "nearest")._set(np.concatenate([desc, desc]),
                                                               np.concatenate([y, y]))
    np.testing.assert_array_equal(twice.scores_batch(queries), clf.scores_batch(queries))
    alone = HistogramClassifier(2, "nearest")._set(np.concatenate([desc[:50], desc[:50]]),
                                                   np.repeat([0, 1], 50))
    s = alone.scores_batch(queries)
    assert np.array_equal(s[:, 0], s[:, 1]) and s.max() > 0.5


def test_logistic_is_near_scikit_learns_optimum(synthetic_places):
    """The logistic scores are linear in the Hellinger features, and the budgeted fit of a
    small training set (SAGA on distinct (view, class) pairs weighted by their counts) ranks
    like scikit-learn's converged optimum on held-out views; classes without views rank
    last."""
    import scipy.sparse
    from sklearn.linear_model import LogisticRegression
    maps, y = synthetic_places
    train = maps[:150] + maps[:50]                   # 50 views twice
    labels = np.concatenate([y[:150], y[:50]])
    clf = HistogramClassifier(8, "logistic", C=10.0).fit(train, labels)   # classes 6, 7 unseen
    feats = hellinger(np.stack([descriptor(m) for m in maps[200:]]))
    got = clf.scores_batch(maps[200:])
    assert got.any(axis=1).all() and got.dtype == np.float64    # no empty view here
    np.testing.assert_allclose(got, feats @ clf.coef_.T + clf.intercept_, rtol=1e-5)
    assert (got[:, 6:] == UNSEEN).all()
    x = lambda ms: scipy.sparse.csr_matrix(hellinger(np.stack([descriptor(m) for m in ms])))
    ref = LogisticRegression(C=10.0, max_iter=1000, tol=1e-8).fit(x(train), labels)
    best = ref.decision_function(x(maps[200:])).argmax(axis=1)
    assert np.mean(got.argmax(axis=1) == best) >= 0.95
    np.testing.assert_allclose(np.stack([clf.scores(m) for m in maps[200:]]), got, atol=1e-6)


def test_logistic_with_two_classes_and_with_one(synthetic_places):
    maps, y = synthetic_places
    keep = y < 2
    two = HistogramClassifier(3, "logistic").fit([m for m, k in zip(maps, keep) if k], y[keep])
    s = two.scores_batch([m for m, k in zip(maps, keep) if k])
    assert np.mean(s[:, :2].argmax(axis=1) == y[keep]) > 0.9
    assert (s[s.any(axis=1), 2] == UNSEEN).all()                 # empty views score all 0
    one = HistogramClassifier(3, "logistic").fit(maps[:5], np.ones(5, np.int64)).scores(maps[0])
    assert one.argmax() == 1 and one[0] == one[2] == UNSEEN


def _hellinger_live(maps):
    from egoloc.histogram import _descriptors
    desc = _descriptors(maps)
    live = np.flatnonzero(desc.any(axis=0))
    return desc, live, np.ascontiguousarray(hellinger(desc[:, live]))


def test_sgd_fit_reaches_scikit_learns_optimum_and_starts_again_where_it_diverges(
        synthetic_places):
    """egoloc's SGD (the fit from SGD_FROM views), given enough epochs on a small set, reaches
    scikit-learn's converged optimum of the same objective (mean cross-entropy plus
    |W|^2 / (2 C n), computed here in float64): the same objective value and weights. Its
    first rate FIT_LR diverges here (an epoch's mean loss passes 1.1 log k): ``_sgd_fit``
    warns and keeps the fit from a tenth of the rate, the same shuffles."""
    from sklearn.linear_model import LogisticRegression
    from egoloc.histogram import FIT_LR, _sgd, _sgd_fit
    maps, y = synthetic_places
    _, _, x = _hellinger_live(maps[:200])
    y, c, n = y[:200], 1.0, 200

    def objective(w, b):
        z = x.astype(np.float64) @ w + b
        z -= z.max(axis=1, keepdims=True)
        return (np.mean(np.log(np.exp(z).sum(axis=1)) - z[np.arange(n), y])
                + np.sum(np.asarray(w, np.float64) ** 2) / (2 * c * n))

    assert _sgd(x, y, 6, c, 0, FIT_LR, epochs=300) is None
    with pytest.warns(RuntimeWarning, match="diverged from rate 100"):
        w, b, rate = _sgd_fit(x, y, 6, c, 0, epochs=300)
    assert rate == FIT_LR / 10
    slower = _sgd(x, y, 6, c, 0, FIT_LR / 10, epochs=300)
    np.testing.assert_array_equal(w, slower[0])
    ref = LogisticRegression(C=c, max_iter=5000, tol=1e-10).fit(x, y)
    assert abs(objective(w, b) - objective(ref.coef_.T, ref.intercept_)) < 1e-5
    np.testing.assert_allclose(w, ref.coef_.T, atol=2e-3)    # |W| up to about 1.2
    unregularised = _sgd(x, y, 6, 1e12, 0, FIT_LR / 10, epochs=300)
    assert objective(*unregularised) > 2 * objective(ref.coef_.T, ref.intercept_)


def test_logistic_by_sgd_places_the_seen_classes_and_live_bins(synthetic_places,
                                                               monkeypatch):
    """From SGD_FROM views on (lowered here) the fit is SGD: its weights land at the seen
    classes' rows and the used bins' columns, unseen classes get weights 0 and intercept
    UNSEEN, bins no view uses stay 0; an empty view (no walk) is a row like any other.
    Below SGD_FROM the fit is SAGA (no rate)."""
    import egoloc.histogram as histogram
    from egoloc.histogram import N_BINS, _logistic, _sgd_fit
    maps, y = synthetic_places
    desc, _, _ = _hellinger_live(maps[:200])
    desc = np.concatenate([desc, np.zeros((1, N_BINS), np.float32)])   # an empty view
    labels = np.array([0, 2, 3, 5, 7, 8])[np.concatenate([y[:200], [1]])]  # 1, 4, 6 unseen
    monkeypatch.setattr(histogram, "SGD_FROM", 150)
    coef, intercept, rate = _logistic(desc, labels, 9, 10.0, seed=3)
    live = np.flatnonzero(desc.any(axis=0))
    seen = np.array([0, 2, 3, 5, 7, 8])
    w, b, kept = _sgd_fit(np.ascontiguousarray(hellinger(desc[:, live])),
                          np.searchsorted(seen, labels), 6, 10.0, 3)
    assert rate == kept
    np.testing.assert_array_equal(coef[np.ix_(seen, live)], w.T)
    np.testing.assert_array_equal(intercept[seen], b)
    assert (coef[[1, 4, 6]] == 0).all() and (intercept[[1, 4, 6]] == UNSEEN).all()
    assert (np.delete(coef, live, axis=1) == 0).all() and len(live) < N_BINS
    clf = HistogramClassifier(9).fit(maps[:200], labels[:200])
    assert clf.fit_rate_ is not None
    monkeypatch.setattr(histogram, "SGD_FROM", 201)
    assert HistogramClassifier(9).fit(maps[:200], labels[:200]).fit_rate_ is None


def test_fit_budget_scores_every_solver_as_the_classifier_does(synthetic_places, tmp_path,
                                                               monkeypatch):
    """The fit-budget study's rows on a small split: egoloc's SAGA row is what
    HistogramClassifier (SAGA below SGD_FROM) scores on the validation views, and the SGD
    row says the rate it kept (rate 100 diverges on a set this small)."""
    import json
    from egoloc.experiments import histogram_study
    from egoloc.experiments.common import topk_accuracy
    maps, y = synthetic_places
    monkeypatch.setattr(histogram_study, "_split", lambda *a: (maps, y, 6, 200))
    rows = histogram_study.fit_budget("ws806", str(tmp_path), 10.0, lbfgs_iters=(50,),
                                      saga_epochs=(), sgd=((300, 512),), progress=False)
    assert [r["solver"] for r in rows] == ["lbfgs", "saga", "sgd"]
    assert rows[0]["rate"] is None and rows[1]["rate"] is None and rows[2]["rate"] == 10.0
    clf = HistogramClassifier(6, "logistic", C=10.0).fit(maps[:200], y[:200])
    assert rows[1]["val_top1"] == topk_accuracy(clf.scores_batch(maps[200:]), y[200:])[1]
    assert all(r["val_top1"] > 0.8 for r in rows)
    saved = json.loads((tmp_path / "ws806-fit-budget.json").read_text())
    assert saved["n_fit"] == 200 and saved["n_val"] == 100 and len(saved["rows"]) == 3
    assert "| sgd | 300 epochs of 512 | 10 |" in (tmp_path / "ws806-fit-budget.md").read_text()


def test_sgd_is_seeded_over_minibatches_with_a_partial_last_one(synthetic_places):
    """Several minibatches an epoch, the last one short (300 = 4 x 64 + 44): the same seed
    gives the same weights, another seed other ones (its own shuffles), and the fit still
    learns the classes."""
    from egoloc.histogram import _sgd
    maps, y = synthetic_places
    _, _, x = _hellinger_live(maps)
    first = _sgd(x, y, 6, 10.0, 0, 1.0, epochs=5, batch=64)
    np.testing.assert_array_equal(first[0], _sgd(x, y, 6, 10.0, 0, 1.0, epochs=5, batch=64)[0])
    assert not np.array_equal(first[0], _sgd(x, y, 6, 10.0, 1, 1.0, epochs=5, batch=64)[0])
    assert np.mean((x @ first[0] + first[1]).argmax(axis=1) == y) > 0.8
