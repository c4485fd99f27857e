import numpy as np
import pytest

from egoloc import dataset
from egoloc.streams import STREAMS
from egoloc.places import GridPlaces, KMeansPlaces


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    cfg = dataset.DatasetConfig("ws806", n_train=120, n_test=40, seed=3)
    return root, cfg, dataset.get(cfg, root=str(root), progress=False)


def test_round_trip_and_reuse(small):
    root, cfg, ds = small
    path = dataset.path_for(cfg, str(root))
    again = dataset.get(cfg, root=str(root), progress=False)      # reused, not rebuilt
    for a, b in zip(ds.train.maps + ds.test.maps, again.train.maps + again.test.maps):
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.edge_index, b.edge_index)
        np.testing.assert_array_equal(a.boxes, b.boxes)
    np.testing.assert_array_equal(ds.train.y, again.train.y)
    assert "-sim" in path
    # labels are the grid classes of the poses; train and test poses differ
    places = GridPlaces(dataset.workspace_for(cfg))
    np.testing.assert_array_equal(places.classify(ds.train.poses), ds.train.y)
    assert not np.isin(ds.test.poses[:, 0], ds.train.poses[:, 0]).any()


def test_truncated_or_foreign_files_are_refused(small, tmp_path):
    root, cfg, _ = small
    data = open(dataset.path_for(cfg, str(root)), "rb").read()
    bad = tmp_path / "cut.npz"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(dataset.DatasetError, match="damaged or not an egoloc dataset"):
        dataset.load(str(bad))
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, a=np.zeros(3))
    with pytest.raises(dataset.DatasetError, match="damaged or not an egoloc dataset"):
        dataset.load(str(foreign))


def test_kmeans_places_are_nearest_centroid(small):
    _, _, ds = small
    km = KMeansPlaces(n_classes=10, seed=0).fit(ds.train.poses)
    emb = km.embed(ds.test.poses)
    brute = np.argmin(((emb[:, None, :] - km.centroids_[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(km.classify(ds.test.poses), brute)


def test_grid_class_ids_follow_the_convention(presets):
    """Plain reference: cells row-major from the lower-left, 12 bins of 30 degrees."""
    ws = presets["ws806"]
    places = GridPlaces(ws)
    poses = ws.sample_free_poses(2000, np.random.default_rng(1))
    cx = np.floor(poses[:, 0] / 2.0).astype(int)
    cy = np.floor(poses[:, 1] / 2.0).astype(int)
    # every cell of this 7 x 4 apartment is a place, so cell index = cy * 7 + cx
    expected = (cy * 7 + cx) * 12 + np.floor(np.degrees(poses[:, 2]) / 30.0).astype(int)
    np.testing.assert_array_equal(places.classify(poses), expected)


def test_default_training_size_is_per_place_class(presets):
    """The default is TRAIN_VIEWS_PER_CLASS views for every place class that the grid of
    each preset really holds (GridPlaces counts the 2 m x 30 deg classes with free space)."""
    from egoloc.places import GridPlaces
    for name, ws in presets.items():
        assert dataset.DatasetConfig(name).n_train == \
            dataset.TRAIN_VIEWS_PER_CLASS * GridPlaces(ws).n_classes, name
    assert dataset.DatasetConfig("ws802", n_train=50).n_train == 50
    with pytest.raises(ValueError, match="ws800, ws801"):
        dataset.DatasetConfig("ws999")


@pytest.mark.parametrize("name", ["ws806", "ws801"])
def test_block_job_equals_the_per_view_path(presets, monkeypatch, name):
    """The batch path (chunks of rendering, the noise into one array, ``parse_many``) gives
    exactly the packed maps of a plain per-view path: render one view, noise it from its
    block's stream, parse, ``_pack``. Blocks of 8 views rendered 3 at a time, so that blocks
    and chunks both split the 20 poses."""
    from egoloc.scene_graph import parse
    from egoloc.workspace import SegmentationNoise
    monkeypatch.setattr(dataset, "BLOCK", 8)
    monkeypatch.setattr(dataset, "CHUNK", 3)
    ws = presets[name]
    poses = ws.sample_free_poses(20, np.random.default_rng(8))
    got = dataset.block_job(name, 1.0, 5, 1, 4, poses)
    noise, maps = SegmentationNoise(1.0), []
    for i, pose in enumerate(poses):
        if i % 8 == 0:
            rng = np.random.default_rng([5, STREAMS["dataset_noise"], 2, 1, 4 + i // 8])
        view, ids = ws.render_with_ids(*pose)
        maps.append(parse(noise(view, rng, ids)))
    want = dataset._pack(maps)
    assert got.keys() == want.keys()
    for key in want:
        assert got[key].dtype == want[key].dtype, key
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    assert len(got["features"]) > 100 and len(got["edges"]) > 100


def test_jobs_per_worker():
    from egoloc.jobs import Runner
    assert dataset._blocks_per_job(Runner(1), 10 ** 6) == 1
    assert dataset._blocks_per_job(Runner(2), 8000) == 1
    assert dataset._blocks_per_job(Runner(2), 80_000) == 10
    assert dataset._blocks_per_job(Runner(2), 10 ** 6) == dataset.JOB_BLOCKS
