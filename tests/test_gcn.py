import json

import numpy as np
import pytest
import torch

from egoloc.gcn import GCN, GCNClassifier, GCNConfig, GCNLayer, collate, train_gcn
from egoloc.rrpf import reciprocal_ranks
from egoloc.scene_graph import N_FEATURES, EgoMap


def random_map(rng, n, p=0.3):
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n) if rng.random() < p]
    return EgoMap.from_features(rng.integers(0, 270, n), pairs)


@pytest.fixture(scope="module", params=["mean", "sum+mean"])
def clf(request):
    """An untrained (freshly initialised) classifier with non-zero biases."""
    config = GCNConfig(n_classes=5, hidden=16, readout=request.param)
    c = GCNClassifier(config)
    model = GCN(config)
    with torch.no_grad():
        for p in (model.conv1.bias, model.conv2.bias):
            p.uniform_(-0.5, 0.5, generator=torch.Generator().manual_seed(1))
    return c._set_model(model)


def test_layer_equals_dense_formula():
    torch.manual_seed(0)
    layer = GCNLayer(5, 3)
    bound = np.sqrt(6 / (5 + 3))
    assert layer.weight.shape == (5, 3) and layer.bias.shape == (3,)
    assert layer.bias.abs().max() == 0 and layer.weight.abs().max() <= bound
    with torch.no_grad():
        layer.bias.copy_(torch.tensor([0.1, -0.2, 0.3]))
    rng = np.random.default_rng(0)
    n = 7
    x = rng.normal(size=(n, 5)).astype(np.float32)
    # directed edges (source, target) and a self-loop (6, 6), which the layer replaces by its own
    edges = np.array([(0, 1), (1, 0), (1, 2), (3, 2), (4, 5), (5, 4), (6, 6), (2, 3), (0, 6)]).T
    a = np.zeros((n, n))
    for s, d in edges.T:
        if s != d:
            a[d, s] = 1.0                    # messages flow source -> target
    a_hat = a + np.eye(n)
    d_inv = np.diag(a_hat.sum(axis=1) ** -0.5)
    w, b = layer.weight.detach().double().numpy(), layer.bias.detach().double().numpy()
    expected = d_inv @ a_hat @ d_inv @ x @ w + b
    got = layer(torch.from_numpy(x), torch.from_numpy(edges)).detach().numpy()
    np.testing.assert_allclose(got, expected, atol=1e-5)


def test_output_invariant_to_node_order(clf):
    rng = np.random.default_rng(1)
    m = random_map(rng, 9)
    perm = rng.permutation(9)
    inv = np.argsort(perm)
    shuffled = EgoMap(m.x[perm], inv[m.edge_index][:, rng.permutation(m.edge_index.shape[1])],
                      m.node_labels[perm], m.boxes[perm])
    np.testing.assert_allclose(clf.scores_batch([shuffled]), clf.scores_batch([m]), atol=1e-5)


def test_batched_equals_one_by_one_and_fast_path(clf):
    rng = np.random.default_rng(2)
    maps = [random_map(rng, n) for n in (1, 6, 12, 3, 25)]
    batched = clf.scores_batch(maps)
    single = np.concatenate([clf.scores_batch([m]) for m in maps])
    fast = np.stack([clf.scores(m) for m in maps])
    assert batched.shape == (5, 5) and fast.dtype == np.float64
    np.testing.assert_allclose(batched, single, atol=1e-5)
    np.testing.assert_allclose(fast, batched, atol=1e-5)
    assert np.abs(batched).max() > 0.05     # not trivially zero


def test_collate_offsets():
    rng = np.random.default_rng(3)
    maps = [random_map(rng, 3), EgoMap.from_features([], []), random_map(rng, 4)]
    x, edge_index, batch_index, n_graphs = collate(maps)
    assert x.shape == (7, 270) and n_graphs == 3
    assert batch_index.tolist() == [0, 0, 0, 2, 2, 2, 2]
    expected = np.concatenate([maps[0].edge_index, maps[2].edge_index + 3], axis=1)
    assert edge_index.tolist() == expected.tolist()


def test_empty_map_scores_uniform(clf):
    rng = np.random.default_rng(4)
    empty = EgoMap.from_features([], [])
    assert clf.scores(empty).tolist() == [0.0] * 5
    s = clf.scores_batch([random_map(rng, 4), empty])
    assert s[1].tolist() == [0.0] * 5 and np.abs(s[0]).max() > 0
    h5 = 1 + 1 / 2 + 1 / 3 + 1 / 4 + 1 / 5
    np.testing.assert_allclose(reciprocal_ranks(clf.scores(empty)), [h5 / 5] * 5, rtol=1e-15)


def plain_reciprocal_ranks(scores):
    """Written plainly: a class's rank is the number of strictly higher scores; a tie of m
    classes at rank r shares the mean of 1/(r+1) .. 1/(r+m)."""
    out = []
    for v in scores:
        r = sum(w > v for w in scores)
        m = sum(w == v for w in scores)
        out.append(sum(1 / (r + j + 1) for j in range(m)) / m)
    return out


def test_reciprocal_ranks():
    rr = reciprocal_ranks(np.array([0.1, 0.5, 0.5, -1.0]))
    assert rr.dtype == np.float64
    np.testing.assert_allclose(rr, [1 / 3, 0.75, 0.75, 1 / 4], rtol=1e-15)   # a shared tie
    both = reciprocal_ranks(np.array([[0.1, 0.5, 0.5, -1.0], [4.0, 3.0, 2.0, 1.0]]))
    np.testing.assert_allclose(both, [[1 / 3, 0.75, 0.75, 1 / 4], [1.0, 1 / 2, 1 / 3, 1 / 4]],
                               rtol=1e-15)
    rng = np.random.default_rng(0)
    for _ in range(50):                          # many ties, against the plain reference
        s = rng.integers(0, 4, size=(3, 11)).astype(float)
        rr = reciprocal_ranks(s)
        for row, ref in zip(rr, s):
            np.testing.assert_allclose(row, plain_reciprocal_ranks(list(ref)), rtol=1e-12)
        np.testing.assert_allclose(rr.sum(-1), sum(1 / j for j in range(1, 12)), rtol=1e-12)


def test_reciprocal_ranks_ignore_class_ids():
    """Relabelling the classes permutes the ranks alike, ties included."""
    rng = np.random.default_rng(1)
    s = rng.integers(0, 3, 40).astype(float)
    perm = rng.permutation(40)
    np.testing.assert_array_equal(reciprocal_ranks(s[perm]), reciprocal_ranks(s)[perm])


def test_checkpoint_round_trip(clf, tmp_path):
    rng = np.random.default_rng(5)
    maps = [random_map(rng, n) for n in (4, 10)]
    clf.extra = {"partition": "grid", "cell_m": 2.0, "sizes": [1, 2]}
    digest = clf.save(tmp_path / "gcn.npz", {"workspace": "ws801"})
    with np.load(tmp_path / "gcn.npz", allow_pickle=False) as raw:
        meta = json.loads(str(raw["__meta__"]))
        assert raw["state.conv1.weight"].shape == (N_FEATURES, 16)
    assert meta["version"] == 2 and meta["config"]["model"]["hidden"] == 16
    assert meta["checksum"] == digest
    back = GCNClassifier.load(tmp_path / "gcn.npz", expect={"workspace": "ws801"})
    assert back.checksum_ == digest
    assert back.config == clf.config and back.extra == clf.extra
    np.testing.assert_array_equal(back.scores_batch(maps), clf.scores_batch(maps))
    np.testing.assert_array_equal(back.scores(maps[1]), clf.scores(maps[1]))


def test_learns_synthetic_places_deterministically(synthetic_places):
    maps, y = synthetic_places
    config = GCNConfig(n_classes=6, epochs=10)
    state, threads = torch.random.get_rng_state(), torch.get_num_threads()
    a = train_gcn(maps[:200], y[:200], config, progress=False)
    assert torch.equal(torch.random.get_rng_state(), state)   # global RNG left alone
    assert torch.get_num_threads() == threads
    acc = np.mean(a.scores_batch(maps[200:]).argmax(axis=1) == y[200:])
    assert acc > 0.9, acc  # chance is 1/6
    b = GCNClassifier(GCNConfig(n_classes=6, epochs=1), progress=False).fit(maps[:64], y[:64])
    c = train_gcn(maps[:64], y[:64], GCNConfig(n_classes=6, epochs=1), progress=False)
    for k, v in b.model_.state_dict().items():
        assert torch.equal(v, c.model_.state_dict()[k]), k
