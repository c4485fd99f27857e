"""Shared fixtures: preset workspaces built once, Numba kernels compiled once per session."""
import numpy as np
import pytest

from egoloc import workspace
from egoloc.scene_graph import EgoMap


@pytest.fixture(scope="session")
def presets():
    """All five preset workspaces, by name."""
    return {name: workspace.load(name) for name in workspace.PRESETS}


@pytest.fixture(scope="session")
def ws801(presets):
    ws = presets["ws801"]
    ws.render(*ws.sample_free_poses(1, np.random.default_rng(0))[0])   # compile the renderer
    return ws


def _synthetic(n, n_classes, rng):
    """Each class is a random 8-node graph; a sample drops nodes (p 0.2), adds two random
    nodes with random edges, and shuffles the node order."""
    protos = [(rng.integers(0, 270, 8), np.triu(rng.random((8, 8)) < 0.4, 1))
              for _ in range(n_classes)]
    maps, y = [], rng.integers(0, n_classes, n)
    for c in y:
        feat, adj = protos[c]
        keep = rng.random(8) > 0.2
        feat = np.concatenate([feat[keep], rng.integers(0, 270, 2)])
        k = len(feat)
        a = np.zeros((k, k), bool)
        a[:k - 2, :k - 2] = adj[np.ix_(keep, keep)]
        a[-2:, :] |= rng.random((2, k)) < 0.3
        a = np.triu(a | a.T, 1)
        perm = rng.permutation(k)
        inv = np.argsort(perm)
        maps.append(EgoMap.from_features(feat[perm], inv[np.argwhere(a)]))
    return maps, y


def _perceived_histogram(ws, n_views):
    """(places, a histogram classifier fit on ``n_views`` perceived views of ``ws``): random
    free poses (seed 0) through the default segmentation noise (seed 1)."""
    from egoloc.histogram import HistogramClassifier
    from egoloc.places import GridPlaces
    from egoloc.scene_graph import parse
    from egoloc.workspace import SegmentationNoise
    places = GridPlaces(ws)
    poses = ws.sample_free_poses(n_views, np.random.default_rng(0))
    views, ids = ws.render_many(poses, True)
    noise, rng = SegmentationNoise(), np.random.default_rng(1)
    clf = HistogramClassifier(places.n_classes).fit(
        [parse(noise(v, rng, i)) for v, i in zip(views, ids)], places.classify(poses))
    return places, clf


@pytest.fixture(scope="session")
def perceived_histogram():
    """``perceived_histogram(ws, n_views)`` -> (places, fitted histogram classifier)."""
    return _perceived_histogram


@pytest.fixture(scope="session")
def synthetic_places():
    """300 synthetic ego-maps of 6 learnable classes (maps, y)."""
    return _synthetic(300, 6, np.random.default_rng(0))
