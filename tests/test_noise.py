import numpy as np
import pytest

from egoloc.workspace.noise import SegmentationNoise, confusion_matrix, mean_iou, pixel_accuracy


@pytest.fixture(scope="module")
def clean_views(presets):
    return {name: ws.render_many(ws.sample_free_poses(300, np.random.default_rng(0)))
            for name, ws in presets.items()}


def test_default_noise_is_pspnet_like_on_every_preset(clean_views):
    noise = SegmentationNoise(seed=1)
    for name, views in clean_views.items():
        noisy = np.stack([noise(v) for v in views])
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


@pytest.mark.parametrize("level", [-0.1, float("nan")])
def test_bad_level_is_refused(level):
    with pytest.raises(ValueError, match=">= 0"):
        SegmentationNoise(level)
