import cv2
import numpy as np
import pytest

from egoloc import LABEL_ID

from egoloc.workspace.noise import (CONFUSION, SegmentationNoise, class_iou, confusion_matrix,
                                    confused, pixel_accuracy)


@pytest.fixture(scope="module")
def views_and_ids(presets):
    return {name: ws.render_many(ws.sample_free_poses(600, np.random.default_rng(0)), True)
            for name, ws in presets.items()}


@pytest.fixture(scope="module")
def clean_views(views_and_ids):
    return {name: v[0] for name, v in views_and_ids.items()}


@pytest.fixture(scope="module")
def perceived_views(views_and_ids):
    noise = SegmentationNoise()          # the default every later stage uses
    return {name: np.stack([noise(v, None, i) for v, i in zip(views, ids)])
            for name, (views, ids) in views_and_ids.items()}


def test_default_noise_is_pspnet_like_on_every_preset(clean_views, perceived_views):
    for name, views in clean_views.items():
        noisy = perceived_views[name]
        acc = pixel_accuracy(views, noisy)
        assert 0.78 <= acc <= 0.82, (name, acc)
        iou = class_iou(confusion_matrix(views, noisy))
        # over 10 meta labels above PSPNet's 0.4168 over 150 classes
        assert 0.42 < np.nanmean(iou) < 0.8, (name, iou)
        # the large surfaces mostly right: most of their pixels kept, the objects' less so
        conf = confusion_matrix(views, noisy)
        recall = np.diag(conf) / np.maximum(conf.sum(1), 1)
        structure = [LABEL_ID[k] for k in ("wall", "floor", "ceiling")]
        assert recall[structure].min() > 0.7, (name, recall)
        # (on ws808 this margin is 0.07 to 0.13 over 9 draws of poses and noise seeds, 600
        # views each: a margin of 0.1 failed on 6 of the 9)
        margin = recall[structure].min() - np.mean(np.delete(recall, structure))
        assert margin > 0.05, (name, recall)


def boundary_band(view, px):
    """Pixels within ``px`` pixels of a label boundary of a clean view."""
    edge = cv2.morphologyEx(view, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    return cv2.dilate(edge.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0


def test_errors_lie_along_boundaries_and_on_small_objects(clean_views, perceived_views):
    from egoloc.scene_graph import label_regions
    views, noisy = clean_views["ws801"][:150], perceived_views["ws801"][:150]
    band = np.stack([boundary_band(v, 8) for v in views])
    wrong = views != noisy
    # the band holds a minority of the pixels but most of the errors, at 3x the error rate
    assert band.mean() < 0.5 and (wrong & band).sum() > 0.55 * wrong.sum()
    assert wrong[band].mean() > 3 * wrong[~band].mean(), (wrong[band].mean(), wrong[~band].mean())
    small, large = [], []           # fraction of each clean region read wrong
    for v, w in zip(views, wrong):
        comp, _, area, _, _ = label_regions(v)
        err = np.bincount(comp.ravel(), weights=w.ravel(), minlength=len(area)) / area
        small += list(err[(area >= 100) & (area < 600)])
        large += list(err[area >= 6000])
    assert np.mean(small) > 2 * np.mean(large), (np.mean(small), np.mean(large))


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
    from egoloc.scene_graph import label_regions
    ws = presets["ws801"]
    noise = SegmentationNoise(seed=4, p_object=0.4, p_swap=0.0, p_miss=0.0, warp_px=0.0,
                              jitter_px=0.0, n_blobs=0.0)
    poses = ws.sample_free_poses(300, np.random.default_rng(2))
    views, ids = ws.render_many(poses, True)
    seen = {}
    for v, i in zip(views, ids):
        out = noise(v, None, i)
        comp = label_regions(v)[0]
        for k in np.unique(comp[v != out]):
            boxes = np.unique(i[comp == k])
            if len(boxes) == 1 and v[comp == k][0] not in (0, 1, 2):   # one object, alone
                seen.setdefault(int(boxes[0]), set()).update(np.unique(out[comp == k]).tolist())
    assert len(seen) >= 5
    assert all(len(labels) == 1 for labels in seen.values()), seen
    assert all((noise(v) == v).all() for v in views[:20])


def test_confusions_are_plausible():
    """Whole objects are misread as what the table makes plausible: sofa -> bed, door -> wall,
    tv -> other; 200 noise seeds, each deciding anew which objects it misreads."""
    from egoloc import LABEL_ID as L
    img = np.full((256, 256), L["wall"], np.uint8)
    img[128:, :] = L["floor"]
    ids = np.full(img.shape, -1, np.int32)
    for i, lab in enumerate(("sofa", "door", "table", "tv")):
        img[40:110, 10 + 60 * i:50 + 60 * i] = L[lab]
        ids[40:110, 10 + 60 * i:50 + 60 * i] = i
    conf = sum(confusion_matrix(img, SegmentationNoise(seed=s)(img, ids=ids)) for s in range(200))
    # about p_object = 0.2 of the seeds misread an object whole (2,800 pixels each)
    assert conf[L["sofa"], L["bed"]] > 20 * (conf[L["sofa"], L["refrigerator"]] + 1)
    assert conf[L["door"], L["wall"]] > 20 * (conf[L["door"], L["tv"]] + 1)
    assert conf[L["tv"], L["other"]] > 20 * (conf[L["tv"], L["bed"]] + 1)
    assert conf[L["sofa"], L["bed"]] > 10 * 2800


def test_confusions_follow_the_table():
    rng = np.random.default_rng(0)
    for true, row in CONFUSION.items():
        picks = np.bincount([confused(true, u) for u in rng.random(4000)], minlength=10)
        weights = np.zeros(10)
        weights[list(row)] = list(row.values())
        np.testing.assert_allclose(picks / 4000, weights / weights.sum(), atol=0.03)
        assert picks[true] == 0
        assert confused(true, np.nextafter(1.0, 0.0)) != true     # the largest draw too


@pytest.mark.parametrize("level", [-0.1, float("nan"), 4.5, float("inf")])
def test_bad_level_is_refused(level):
    with pytest.raises(ValueError, match="in 0..4"):
        SegmentationNoise(level)


def reference_noise(noise, labels, rng, ids=None):
    """Plain reference of ``SegmentationNoise.__call__``: the region loop in Python with
    cv2.dilate, the fields by cv2.resize, both resamplings by cv2.remap, then the blobs."""
    from egoloc.scene_graph import label_regions
    from egoloc.workspace.noise import STRUCTURE
    lv = noise.level
    if lv == 0:
        return labels.copy()
    p_object, p_swap, p_miss = (min(1.0, p * lv) for p in
                                (noise.p_object, noise.p_swap, noise.p_miss))
    out = labels.copy()
    comp, region_label, area, bbox, first = label_regions(labels)
    for k in range(len(area)):
        u, pick = rng.random(), rng.random()
        lab = int(region_label[k])
        x0, y0 = max(bbox[k, 0] - 2, 0), max(bbox[k, 1] - 2, 0)
        x1, y1 = bbox[k, 2] + 3, bbox[k, 3] + 3
        big = min(1.0, noise.big_px / area[k])
        thin = min(bbox[k, 2] - bbox[k, 0], bbox[k, 3] - bbox[k, 1]) + 1 < noise.thin_px
        if (area[k] < noise.small_px or thin) and u < p_miss:
            mask = comp[y0:y1, x0:x1] == k
            ring = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & ~mask
            around = labels[y0:y1, x0:x1][ring]
            if around.size:
                out[y0:y1, x0:x1][mask] = np.bincount(around, minlength=10).argmax()
            continue
        obj = -1 if ids is None or lab in STRUCTURE else int(np.asarray(ids).ravel()[first[k]])
        if obj >= 0 and noise._object_u[obj] < p_object * big:
            out[y0:y1, x0:x1][comp[y0:y1, x0:x1] == k] = confused(lab, noise._object_pick[obj])
        elif lab not in STRUCTURE and u < p_swap * big:
            out[y0:y1, x0:x1][comp[y0:y1, x0:x1] == k] = confused(lab, pick)
    h, w = out.shape
    grid_u, grid_v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    fields = []
    for _ in range(2):
        coarse = rng.normal(0.0, noise.warp_px * lv, size=(h // noise.warp_cell_px + 2,
                                                           w // noise.warp_cell_px + 2))
        field = cv2.resize(coarse.astype(np.float32), (w // 4, h // 4),
                           interpolation=cv2.INTER_CUBIC)
        field += rng.normal(0.0, noise.jitter_px * lv, size=(h // 4, w // 4)).astype(np.float32)
        fields.append(cv2.resize(field, (w, h), interpolation=cv2.INTER_LINEAR))
    s = noise.structure_scale
    strong = cv2.remap(out, grid_u + fields[0], grid_v + fields[1], cv2.INTER_NEAREST,
                       borderMode=cv2.BORDER_REFLECT)
    weak = cv2.remap(out, grid_u + s * fields[0], grid_v + s * fields[1], cv2.INTER_NEAREST,
                     borderMode=cv2.BORDER_REFLECT)
    out = np.where((strong <= 2) & (weak <= 2), weak, strong)
    for _ in range(rng.poisson(noise.n_blobs * lv)):
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        axes = (int(rng.integers(6, 30)), int(rng.integers(6, 30)))
        under = int(out[centre[1], centre[0]])
        cv2.ellipse(out, centre, axes, float(rng.uniform(0, 180)), 0, 360,
                    confused(under, rng.random()), -1)
    return out


@pytest.mark.parametrize("level, params", [(1.0, {}), (0.4, {}), (4.0, {}),
                                           (1.0, {"p_swap": 0.5, "n_blobs": 4.0})])
def test_noise_equals_the_plain_opencv_reference(views_and_ids, level, params):
    """Exactly the reference's labels, and the generator left in the same state: on views of
    two presets with and without box ids (level 4 displaces past the view's size), and on
    crops whose sides are not multiples of 4 (fields resized by OpenCV)."""
    noise = SegmentationNoise(level, seed=3, **params)
    for name in ("ws801", "ws808"):
        views, ids = views_and_ids[name]
        for i in range(12):
            crop = (slice(None), slice(None)) if i < 8 else (slice(3, 250), slice(0, 246))
            view, box_ids = np.ascontiguousarray(views[i][crop]), ids[i][crop]
            given = box_ids if i % 2 else None
            fast, slow = np.random.default_rng([i, 7]), np.random.default_rng([i, 7])
            np.testing.assert_array_equal(noise(view, fast, given),
                                          reference_noise(noise, view, slow, given))
            assert fast.random() == slow.random()
