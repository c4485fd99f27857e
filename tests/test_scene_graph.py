import cv2
import numpy as np
import pytest

from egoloc.scene_graph import N_FEATURES, EgoMap, label_regions, parse, parse_many


def hand_drawn():
    """48 x 48 view, S_o = 48 * 48 / 16 = 144 px, grid cells 16 px wide."""
    img = np.zeros((48, 48), np.uint8)          # wall everywhere ...
    img[32:, :] = 1                             # floor: rows 32..47, all columns
    img[2:14, 2:14] = 3                         # bed: 12 x 12 px at the top-left
    img[20:30, 30:46] = 5                       # table: rows 20..29, cols 30..45
    img[36:46, 20:30] = 5                       # second table, inside the floor
    return img


def test_hand_drawn_features_and_edges():
    m = parse(hand_drawn())
    # nodes by label, then raster order of the first pixel:
    #   wall  bbox (0,0)-(47,31) S=1536 >= 6*144 -> large(2); centre (24, 16) -> row 1 col 1 -> 4
    #   floor bbox (0,32)-(47,47) S=768: 144 <= S < 864 -> medium(1); centre (24, 40) -> 7
    #   bed   bbox (2,2)-(13,13) S=144 -> medium(1); centre (8, 8) -> cell 0
    #   table bbox (30,20)-(45,29) S=160 -> medium(1); centre (38, 25) -> row 1 col 2 -> 5
    #   table bbox (20,36)-(29,45) S=100 -> small(0); centre (25, 41) -> row 2 col 1 -> 7
    expected = [0 * 27 + 2 * 9 + 4, 1 * 27 + 1 * 9 + 7, 3 * 27 + 1 * 9 + 0,
                5 * 27 + 1 * 9 + 5, 5 * 27 + 0 * 9 + 7]
    assert m.x.shape == (5, N_FEATURES) and m.x.dtype == np.float32
    assert m.x.sum(axis=1).tolist() == [1.0] * 5
    assert m.x.argmax(axis=1).tolist() == expected
    assert m.node_labels.tolist() == [0, 1, 3, 5, 5]
    assert m.boxes.tolist() == [[0, 0, 47, 31], [0, 32, 47, 47], [2, 2, 13, 13],
                                [30, 20, 45, 29], [20, 36, 29, 45]]
    # wall's box contains bed and table; floor's box contains the second table
    undirected = {(0, 2), (0, 3), (1, 4)}
    expected_edges = sorted(undirected | {(b, a) for a, b in undirected})
    assert m.edge_index.dtype == np.int64
    assert sorted(map(tuple, m.edge_index.T.tolist())) == expected_edges


def test_touching_boxes_share_an_edge():
    img = np.zeros((30, 30), np.uint8)
    img[0:10, 0:10] = 3        # bed   box u 0..9,   v 0..9
    img[10:20, 10:20] = 5      # table box u 10..19, v 10..19: meets the bed's only at a corner
    img[0:10, 20:30] = 6       # sofa  box u 20..29, v 0..9
    img[9:19, 19] = 7          # fridge box u 19, v 9..18: inside the table's, left of the sofa's
    m = parse(img, min_area=10)
    assert m.node_labels.tolist() == [0, 3, 5, 6, 7]
    pairs = {tuple(sorted(p)) for p in m.edge_index.T.tolist()}
    # the wall's box is the whole view, so it meets every other box
    assert pairs == {(0, 1), (0, 2), (0, 3), (0, 4), (2, 4)}


def test_min_area_rule():
    img = np.zeros((64, 64), np.uint8)
    img[5:14, 5:16] = 3        # 9 x 11 = 99 px: dropped
    img[30:40, 30:40] = 5      # 10 x 10 = 100 px: kept
    m = parse(img)
    assert m.node_labels.tolist() == [0, 5]
    assert parse(img, min_area=99).node_labels.tolist() == [0, 3, 5]


def test_diagonal_pixels_are_one_region():
    img = np.zeros((40, 40), np.uint8)
    img[0:10, 0:10] = 3
    img[10:20, 10:20] = 3      # touches the first square only at a corner
    m = parse(img)
    assert m.node_labels.tolist() == [0, 3]
    assert m.boxes[1].tolist() == [0, 0, 19, 19]


def test_components_match_opencv():
    rng = np.random.default_rng(3)
    img = rng.integers(0, 3, (64, 80)).astype(np.uint8)
    img = cv2.resize(img, (160, 128), interpolation=cv2.INTER_NEAREST)
    m = parse(img, min_area=1)
    ref = []
    for lab in range(10):
        n, _, stats, _ = cv2.connectedComponentsWithStats((img == lab).view(np.uint8), connectivity=8)
        ref += [(lab, x, y, x + w - 1, y + h - 1) for x, y, w, h, _ in stats[1:]]
    got = [(int(lab), *map(int, box)) for lab, box in zip(m.node_labels, m.boxes)]
    assert sorted(got) == sorted(ref)
    assert [g[0] for g in got] == sorted(g[0] for g in got)


def test_empty_view():
    m = parse(np.zeros((32, 32), np.uint8), min_area=32 * 32 + 1)
    assert m.n_nodes == 0 and m.x.shape == (0, N_FEATURES)
    assert m.edge_index.shape == (2, 0) and m.boxes.shape == (0, 4) and m.node_labels.shape == (0,)


@pytest.mark.parametrize("bad", [np.full((8, 8), 10, np.uint8), np.full((8, 8), -1, np.int64)])
def test_labels_out_of_range(bad):
    with pytest.raises(ValueError, match=r"0\.\.9"):
        parse(bad)


def test_from_features():
    m = EgoMap.from_features([5, 30, 269], [(0, 1), (1, 2)])
    assert m.node_labels.tolist() == [0, 1, 9]
    assert m.edge_index.tolist() == [[0, 1, 1, 2], [1, 2, 0, 1]]


def flood_fill_regions(img):
    """Plain reference of ``label_regions``: a breadth-first fill from each unlabelled pixel
    in raster order, 8-connected."""
    from collections import deque
    h, w = img.shape
    comp = np.full((h, w), -1, np.int32)
    label, area, bbox, first = [], [], [], []
    for v in range(h):
        for u in range(w):
            if comp[v, u] >= 0:
                continue
            k = len(label)
            comp[v, u] = k
            todo, box, n = deque([(v, u)]), [u, v, u, v], 0
            while todo:
                y, x = todo.popleft()
                n += 1
                box = [min(box[0], x), min(box[1], y), max(box[2], x), max(box[3], y)]
                for yy in range(max(y - 1, 0), min(y + 2, h)):
                    for xx in range(max(x - 1, 0), min(x + 2, w)):
                        if comp[yy, xx] < 0 and img[yy, xx] == img[v, u]:
                            comp[yy, xx] = k
                            todo.append((yy, xx))
            label.append(img[v, u])
            area.append(n)
            bbox.append(box)
            first.append(v * w + u)
    return comp, np.array(label), np.array(area), np.array(bbox).reshape(-1, 4), np.array(first)


@pytest.mark.parametrize("shape, n_labels", [((1, 1), 2), ((7, 13), 3), ((9, 17), 2),
                                             ((40, 67), 4), ((64, 64), 10), ((1, 70), 3),
                                             ((70, 1), 3)])
def test_label_regions_equal_a_flood_fill(shape, n_labels):
    """Widths that are and are not multiples of the 8 pixels the run scan reads at a time."""
    rng = np.random.default_rng(sum(shape))
    img = rng.integers(0, n_labels, shape).astype(np.uint8)
    if shape[0] > 8 and shape[1] > 8:          # blocky too: long runs, few regions
        img = cv2.resize(img[::4, ::4], shape[::-1], interpolation=cv2.INTER_NEAREST)
    got, want = label_regions(img), flood_fill_regions(img)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(label_regions(img, False)[1:], want[1:]):
        np.testing.assert_array_equal(a, b)


def test_parse_many_equals_parse_of_each_view(ws801):
    from egoloc.workspace import SegmentationNoise
    poses = ws801.sample_free_poses(12, np.random.default_rng(4))
    views, ids = ws801.render_many(poses, True)
    rng = np.random.default_rng(5)
    views = np.stack([v if i % 3 == 0 else SegmentationNoise()(v, rng, b)
                      for i, (v, b) in enumerate(zip(views, ids))])
    views[5] = 0                                # one region only: no edges
    flat = parse_many(views)
    for i, v in enumerate(views):
        m = parse(v)
        a, b = flat["node_ptr"][i:i + 2]
        c, d = flat["edge_ptr"][i:i + 2]
        np.testing.assert_array_equal(flat["features"][a:b], np.argmax(m.x, axis=1))
        np.testing.assert_array_equal(flat["boxes"][a:b], m.boxes)
        np.testing.assert_array_equal(flat["edges"][c:d], m.edge_index.T)
    assert flat["node_ptr"][-1] == len(flat["features"])
    assert flat["edge_ptr"][-1] == len(flat["edges"])
    empty = parse_many(views[:0])
    assert empty["features"].shape == (0,) and empty["edges"].shape == (0, 2)
    assert empty["node_ptr"].tolist() == [0] == empty["edge_ptr"].tolist()
    views[7, 3, 3] = 10
    with pytest.raises(ValueError, match=r"0\.\.9, got 10"):
        parse_many(views)
