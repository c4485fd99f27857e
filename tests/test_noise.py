import numpy as np
import pytest

from egoloc import LABEL_ID

from egoloc.workspace.noise import SegmentationNoise, confusion_matrix, mean_iou, pixel_accuracy


@pytest.fixture(scope="module")
def views_and_ids(presets):
    return {name: ws.render_many(ws.sample_free_poses(600, np.random.default_rng(0)), True)
            for name, ws in presets.items()}


@pytest.fixture(scope="module")
def clean_views(views_and_ids):
    return {name: v[0] for name, v in views_and_ids.items()}


def test_default_noise_is_pspnet_like_on_every_preset(views_and_ids):
    noise = SegmentationNoise()          # the default every later stage uses
    for name, (views, ids) in views_and_ids.items():
        noisy = np.stack([noise(v, None, i) for v, i in zip(views, ids)])
        acc = pixel_accuracy(views, noisy)
        assert 0.78 <= acc <= 0.82, (name, acc)
        assert 0.3 < mean_iou(confusion_matrix(views, noisy)) < 0.75


def test_level_zero_is_clean_and_noise_grows_with_level(clean_views):
    views = clean_views["ws806"][:60]
    assert all((SegmentationNoise(0.0)(v) == v).all() for v in views)
    accs = [pixel_accuracy(views, np.stack([SegmentationNoise(lv, seed=2)(v) for v in views]))
            for lv in (0.25, 1.0, 2.0)]
    assert accs[0] > accs[1] > accs[2]


def test_noise_is_seeded(clean_views):
    v = clean_views["ws801"][3]
    a = SegmentationNoise(seed=5)(v)
    b = SegmentationNoise(seed=5)(v)
    c = SegmentationNoise(seed=6)(v)
    assert (a == b).all() and (a != c).any()
    rng = np.random.default_rng(9)
    np.testing.assert_array_equal(SegmentationNoise()(v, np.random.default_rng(9)),
                                  SegmentationNoise(seed=123)(v, rng))


def test_objects_are_misread_consistently(presets):
    """The persistent part: an object misread in one view is misread the same way in
    another view of it; without box ids only the per-view part acts."""
    ws = presets["ws801"]
    noise = SegmentationNoise(seed=4, p_swap=0.0, p_miss=0.0, warp_px=0.0, jitter_px=0.0,
                              n_blobs=0.0)
    poses = ws.sample_free_poses(300, np.random.default_rng(2))
    views, ids = ws.render_many(poses, True)
    seen = {}
    # furniture of labels that never touch a same-label neighbour (one box, one region)
    single = np.isin(ws.boxes[:, 6], [LABEL_ID[k] for k in ("bed", "sofa", "tv", "table",
                                                             "refrigerator")])
    for v, i in zip(views, ids):
        out = noise(v, None, i)
        for box in np.unique(i[(v != out) & single[i]]):
            seen.setdefault(int(box), set()).update(np.unique(out[(i == box) & (v != out)]).tolist())
    assert len(seen) >= 5
    assert all(len(labels) == 1 for labels in seen.values()), seen
    assert all((noise(v) == v).all() for v in views[:20])


def test_confusions_are_plausible():
    from egoloc import LABEL_ID as L
    img = np.full((256, 256), L["wall"], np.uint8)
    img[128:, :] = L["floor"]
    for i, lab in enumerate(("sofa", "door", "table", "tv")):
        img[40:110, 10 + 60 * i:50 + 60 * i] = L[lab]
    conf = sum(confusion_matrix(img, SegmentationNoise(seed=s)(img)) for s in range(80))
    # whole regions go to plausible classes: sofa -> bed, door -> wall, tv -> other
    assert conf[L["sofa"], L["bed"]] > 20 * (conf[L["sofa"], L["refrigerator"]] + 1)
    assert conf[L["door"], L["wall"]] > 20 * (conf[L["door"], L["tv"]] + 1)
    assert conf[L["tv"], L["other"]] > 20 * (conf[L["tv"], L["bed"]] + 1)


@pytest.mark.parametrize("level", [-0.1, float("nan"), 4.5, float("inf")])
def test_bad_level_is_refused(level):
    with pytest.raises(ValueError, match="in 0..4"):
        SegmentationNoise(level)
