import numpy as np
import pytest

from egoloc import LABEL_ID, workspace
from egoloc.places import GridPlaces

EXPECTED_CLASSES = {"ws800": 576, "ws801": 648, "ws802": 720, "ws806": 336, "ws808": 576}


def brute_force_view(ws, x, y, theta):
    """Plain reference: every pixel's 3-D ray against every box (slab test), first entry wins."""
    cam = ws.camera
    f = cam.focal
    u = np.arange(cam.width) + 0.5
    v = np.arange(cam.height) + 0.5
    lat = cam.width / 2 - u[None, :]
    up = cam.height / 2 - v[:, None]
    fwd = np.array([np.cos(theta), np.sin(theta)])
    left = np.array([-np.sin(theta), np.cos(theta)])
    dx = f * fwd[0] + lat * left[0] + 0 * up
    dy = f * fwd[1] + lat * left[1] + 0 * up
    dz = up + 0 * lat
    origin = (x, y, cam.eye_z)
    best = np.full(dx.shape, np.inf)
    label = np.full(dx.shape, 255, np.uint8)
    with np.errstate(divide="ignore", invalid="ignore"):
        for box in ws.boxes:
            lo = np.zeros(dx.shape)
            hi = np.full(dx.shape, np.inf)
            for axis, d in enumerate((dx, dy, dz)):
                a = (box[axis] - origin[axis]) / d
                b = (box[axis + 3] - origin[axis]) / d
                lo = np.maximum(lo, np.minimum(a, b))
                hi = np.minimum(hi, np.maximum(a, b))
            hit = (lo <= hi) & (lo < best)
            best[hit] = lo[hit]
            label[hit] = int(box[6])
    return label


def test_class_counts_match_paper(presets):
    for name, n in EXPECTED_CLASSES.items():
        assert GridPlaces(presets[name]).n_classes == n, name


def test_generation_is_deterministic_by_seed():
    a = workspace.generate(123, 7, 5)
    b = workspace.generate(123, 7, 5)
    c = workspace.generate(124, 7, 5)
    np.testing.assert_array_equal(a.boxes, b.boxes)
    assert a.boxes.shape != c.boxes.shape or not np.array_equal(a.boxes, c.boxes)


def test_presets_have_the_rooms_and_furniture_of_a_home(presets):
    for name, ws in presets.items():
        kinds = [r.kind for r in ws.rooms]
        assert kinds.count("bedroom") >= 2 and "kitchen" in kinds and "living" in kinds, name
        labels = set(ws.boxes[:, 6].astype(int))
        assert set(LABEL_ID.values()) <= labels, (name, labels)


def test_unknown_workspace_names_the_presets():
    with pytest.raises(ValueError, match="ws800, ws801"):
        workspace.load("ws999")


def test_renderer_agrees_with_brute_force(presets, ws801):
    rng = np.random.default_rng(7)
    agree = []
    for ws in presets.values():
        for pose in ws.sample_free_poses(6, rng):
            agree.append(np.mean(ws.render(*pose) == brute_force_view(ws, *pose)))
    assert min(agree) >= 0.99 and np.mean(agree) >= 0.995, (min(agree), np.mean(agree))


def test_floor_below_and_ceiling_above(ws801):
    rng = np.random.default_rng(1)
    h = ws801.camera.height
    for pose in ws801.sample_free_poses(50, rng):
        view = ws801.render(*pose)
        rows_floor = np.nonzero(view == LABEL_ID["floor"])[0]
        rows_ceil = np.nonzero(view == LABEL_ID["ceiling"])[0]
        assert (rows_floor >= h // 2).all() and (rows_ceil < h // 2).all()
        assert (view != 255).all()          # closed world: every ray hits a box


def bare_wall_spots(ws, dist=0.3):
    """Poses ``dist`` m in front of a wall face, facing it, with nothing but wall within
    0.6 m either side along the face (no window, picture, door or furniture)."""
    b = ws.boxes
    wall = LABEL_ID["wall"]
    others = b[~np.isin(b[:, 6], [wall, LABEL_ID["floor"], LABEL_ID["ceiling"]])]
    spots = []
    for w in b[(b[:, 6] == wall) & (b[:, 5] - b[:, 2] > 2.0)]:
        for normal in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            along = 0 if normal[0] == 0 else 1          # axis running along the face
            lo, hi = w[along], w[along + 3]
            face = w[1 - along + (3 if normal[1 - along] > 0 else 0)]
            for t in np.arange(lo + 0.6, hi - 0.6, 0.5):
                p = np.zeros(2)
                p[along], p[1 - along] = t, face + normal[1 - along] * dist
                near = ((others[:, along] < t + 0.6) & (others[:, along + 3] > t - 0.6)
                        & (others[:, 1 - along] < max(face, p[1 - along]) + 0.05)
                        & (others[:, 4 - along] > min(face, p[1 - along]) - 0.05))
                if not near.any() and ws.is_free(*p):
                    spots.append((p[0], p[1], np.arctan2(-normal[1], -normal[0])))
    return spots


def test_close_to_a_wall_sees_mostly_wall(ws801):
    spots = bare_wall_spots(ws801)
    assert len(spots) >= 10
    seen = [np.mean(ws801.render(*p) == LABEL_ID["wall"]) for p in spots]
    assert np.median(seen) > 0.95 and np.mean(np.array(seen) > 0.6) > 0.95, seen


def test_random_actions_never_end_in_obstacles(ws801):
    rng = np.random.default_rng(3)
    poses = ws801.sample_free_poses(100, rng)
    ends = []
    for i in range(10_000):
        pose = poses[i % 100]
        action = (rng.uniform(-180, 180), rng.uniform(0, 3.0))
        new, info = ws801.step(pose, action, rng)
        poses[i % 100] = new
        ends.append(new)
        assert 0 <= info["forward"] <= max(action[1] * 1.5, 0.1)
    ends = np.array(ends)
    assert ws801.is_free(ends[:, 0], ends[:, 1]).all()
    # the walk is long enough to hit walls often
    assert np.linalg.norm(ends[-100:, :2] - ends[:100, :2], axis=1).mean() > 1.0


def test_step_reports_executed_motion(ws801):
    pose = ws801.sample_free_poses(1, np.random.default_rng(5))[0]
    new, info = ws801.step(pose, (90.0, 0.0))
    assert info == {"rotation": pytest.approx(np.pi / 2), "forward": 0.0, "collided": False}
    assert new[2] == pytest.approx((pose[2] + np.pi / 2) % (2 * np.pi))
    # driving into the exterior wall (0.2 m thick) stops at the edge of the first occupied
    # raster cell: y = 0.35, where a 5 cm cell first fits the 0.1 m disc everywhere inside
    x = next(x for x in np.arange(0.5, 17.5, 0.1)
             if ws801.is_free(np.full(80, x), np.linspace(0.351, 1.1, 80)).all())
    assert not ws801.is_free(x, 0.349)
    new, info = ws801.step(np.array([x, 1.0, -np.pi / 2]), (0.0, 5.0))
    assert info["collided"] and new[1] == pytest.approx(0.35, abs=2e-6)
    assert info["forward"] == pytest.approx(0.65, abs=2e-6)


def test_sample_free_poses_are_free_and_seeded(ws801):
    a = ws801.sample_free_poses(500, np.random.default_rng(0))
    b = ws801.sample_free_poses(500, np.random.default_rng(0))
    np.testing.assert_array_equal(a, b)
    assert ws801.is_free(a[:, 0], a[:, 1]).all()
    assert ((a[:, 2] >= 0) & (a[:, 2] < 2 * np.pi)).all()


def test_sampled_pose_prefixes_do_not_depend_on_n(ws801):
    a = ws801.sample_free_poses(3, np.random.default_rng(4))
    b = ws801.sample_free_poses(2000, np.random.default_rng(4))
    np.testing.assert_array_equal(a, b[:3])


def test_doorways_connect_the_rooms(presets):
    """Free space is one connected region but for small pockets behind furniture."""
    from scipy import ndimage
    for name, ws in presets.items():
        lab, _ = ndimage.label(ws.free_map)
        sizes = np.bincount(lab.ravel())[1:]
        assert sizes.max() >= 0.95 * sizes.sum(), (name, np.sort(sizes)[::-1][:4])
        for room in ws.rooms:                    # every room reaches the main region
            x0, y0, x1, y1 = (int(v / ws.raster_res) for v in room.rect)
            assert (lab[y0:y1, x0:x1] == sizes.argmax() + 1).any(), (name, room.kind)


@pytest.mark.parametrize("width, height", [(256, 255), (0, 256), (256, 0)])
def test_camera_refuses_odd_or_empty_images(width, height):
    from egoloc.workspace import Camera
    with pytest.raises(ValueError, match="even height"):
        Camera(width, height)


def test_render_paths_agree(ws801):
    """render, render_with_ids and render_many (ids written by column, returned transposed)
    give exactly render_view's row-major labels and ids."""
    from egoloc.workspace.render import render_view
    cam = ws801.camera
    poses = ws801.sample_free_poses(6, np.random.default_rng(12))
    views, ids = ws801.render_many(poses, True)
    for pose, view, box_ids in zip(poses, views, ids):
        labels = np.empty((cam.height, cam.width), np.uint8)
        want_ids = np.empty((cam.height, cam.width), np.int32)
        render_view(ws801.boxes, *pose, cam.width, cam.height, cam.focal, cam.eye_z, 0.0,
                    2.5, labels, want_ids, np.empty((1, 1), np.float32), False)
        np.testing.assert_array_equal(view, labels)
        np.testing.assert_array_equal(box_ids, want_ids)
        one, one_ids = ws801.render_with_ids(*pose)
        np.testing.assert_array_equal(one, labels)
        np.testing.assert_array_equal(one_ids, want_ids)
        np.testing.assert_array_equal(ws801.render(*pose), labels)
    assert ids.shape == views.shape and ids.dtype == np.int32
