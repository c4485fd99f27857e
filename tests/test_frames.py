"""Recorded workspaces (egoloc-frames): the round trip and the ADE20K relabelling give the live
ego-maps byte for byte, a lattice recording runs every episode mode, a recording's motion
agrees with a plain nearest-pose search, and bad recordings are one clear line."""
import json
import math
import os
import shutil

import cv2
import numpy as np
import pytest

from egoloc import dataset, workspace
from egoloc.cli import main
from egoloc.labels import ADE20K150_OF, LABEL_ID, LABELS
from egoloc.places import GridPlaces
from egoloc.scene_graph import parse
from egoloc.streams import STREAMS
from egoloc.workspace import frames


def same_maps(a, b):
    return (np.array_equal(a.x, b.x) and np.array_equal(a.edge_index, b.edge_index)
            and np.array_equal(a.boxes, b.boxes))


@pytest.fixture(scope="module")
def ws806(presets):
    return presets["ws806"]


@pytest.fixture(scope="module")
def lattice_poses(ws806):
    """A 1 m x 30 deg lattice over ws806's free space."""
    return frames.lattice_poses(ws806, 1.0, 30)


@pytest.fixture(scope="module")
def recording(ws806, lattice_poses, tmp_path_factory):
    """ws806's 1 m lattice exported clean, egoloc labels."""
    out = tmp_path_factory.mktemp("rec") / "ws806-lattice"
    frames.export(ws806, str(out), lattice_poses, lattice=(1.0, 30), progress=False)
    return str(out)


def test_round_trip_and_ade20k_relabelling_give_the_live_ego_maps(ws806, lattice_poses,
                                                                   recording, tmp_path):
    rec = workspace.load(recording)
    assert len(rec.poses) == len(lattice_poses) > 300
    assert np.array_equal(rec.free_map, ws806.free_map) and rec.extent == ws806.extent
    assert np.array_equal(GridPlaces(rec).classify(rec.poses),
                          GridPlaces(ws806).classify(lattice_poses))
    ade = str(tmp_path / "ade")
    frames.export(ws806, ade, lattice_poses, labels="ade20k150", lattice=(1.0, 30),
                  progress=False)
    ade_id = np.array([ADE20K150_OF[name] for name in LABELS])    # wall 0, floor 3, ...
    for i in (0, 100, 333):
        stored = cv2.imread(os.path.join(ade, "frames", f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(stored, ade_id[ws806.render(*lattice_poses[i])])
    ade_rec = workspace.load(ade)
    for pose in lattice_poses:
        live = parse(ws806.render(*pose))
        assert same_maps(parse(rec.render(*pose)), live)
        assert same_maps(parse(ade_rec.render(*pose)), live)


def test_a_perceived_export_stores_the_noisy_views(ws806, lattice_poses, tmp_path):
    from egoloc.workspace import SegmentationNoise
    poses = lattice_poses[:40]
    out = str(tmp_path / "perceived")
    frames.export(ws806, out, poses, SegmentationNoise(1.0, 3), lattice=(1.0, 30), seed=5,
                  progress=False)
    noise, rng = SegmentationNoise(1.0, 3), np.random.default_rng([5, STREAMS["export_noise"]])
    rec = workspace.load(out)
    for pose in poses:
        clean, ids = ws806.render_with_ids(*pose)
        assert np.array_equal(rec.render(*pose), noise(clean, rng, ids))


def _angle(a, b):
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def _plain_nearest(poses, pose, step, bin_rad, towards):
    """Index of the recorded pose nearest ``pose`` by a plain search: position within step / 2
    in x and y (nearest by the larger offset), then heading within bin / 2, a tie of headings
    to the one nearer ``towards``; -1 if none."""
    near = []
    for i, (x, y, th) in enumerate(poses):
        dpos = max(abs(x - pose[0]), abs(y - pose[1]))
        dth = _angle(th, pose[2])
        if dpos <= step / 2 + 1e-9 and dth <= bin_rad / 2 + 1e-9:
            near.append((round(dpos, 6), round(dth, 6), round(_angle(th, towards), 6), i))
    return min(near)[3] if near else -1


def test_recorded_motion_matches_a_plain_nearest_pose_search(recording):
    from egoloc.episode import TABLE1_ACTIONS
    from egoloc.workspace.motion import free_run
    rec = workspace.load(recording)
    rng = np.random.default_rng(0)
    moved = collided = 0
    bin_rad = math.radians(30)
    for k in rng.integers(0, len(rec.poses), 60):
        pose = rec.poses[k]
        for r, f in TABLE1_ACTIONS:
            new, info = rec.step(pose, (r, f))
            th = (pose[2] + math.radians(r)) % (2 * math.pi)
            here = rec.poses[_plain_nearest(rec.poses, (pose[0], pose[1], th), 1.0, bin_rad,
                                            pose[2])]
            if r % 30 == 0:                         # a turn by whole bins is exact
                assert _angle(here[2], th) < 1e-9
            else:                                   # +-45 deg: the smaller of the two turns
                assert _angle(here[2], pose[2]) == pytest.approx(math.radians(30))
            c, s = math.cos(here[2]), math.sin(here[2])
            goal = (here[0] + f * c, here[1] + f * s, here[2])
            arrived = _plain_nearest(rec.poses, goal, 1.0, bin_rad, here[2]) if f else -1
            x0, y0, inv, nx, ny = rec.raster_grid
            path_free = f == 0 or free_run(float(here[0]), float(here[1]), c, s, f,
                                           rec.clearance, nx, ny, x0, y0, inv) >= f - 1e-9
            if arrived >= 0 and path_free:
                assert np.array_equal(new, rec.poses[arrived]) and not info["collided"]
                assert info["forward"] == pytest.approx(np.hypot(*(new[:2] - here[:2])))
                moved += 1
            else:
                assert info["collided"] == (f > 0) and info["forward"] == 0
                assert np.array_equal(new, here)
                collided += f > 0
    assert moved > 100 and collided > 10            # both cases were exercised


def test_a_lattice_recording_runs_dataset_training_and_every_episode_mode(recording, tmp_path):
    from egoloc import classifiers
    from egoloc.episode import MODES, TABLE1_ACTIONS, Robot
    from egoloc.planners import NNQPlanner
    from egoloc.rrpf import RRPF
    cfg = dataset.DatasetConfig(recording, n_test=10_000)
    rec = workspace.load(recording)
    test = rec.split()
    import hashlib                                     # the documented rule, pose by pose
    assert np.array_equal(test, [int.from_bytes(hashlib.sha256(
        f"{x:.3f},{y:.3f}".encode()).digest()[:8], "big") % 5 == 0 for x, y, _ in rec.poses])
    assert 0 < test.sum() < len(test)
    assert (cfg.n_train, cfg.n_test, cfg.noise_level) == ((~test).sum(), test.sum(), 0.0)
    ds = dataset.get(cfg, root=str(tmp_path / "data"))
    held_out = {tuple(p) for p in np.round(ds.test.poses[:, :2], 6)}
    assert not held_out & {tuple(p) for p in np.round(ds.train.poses[:, :2], 6)}
    maps = {tuple(p): m for p, m in zip(np.round(rec.poses, 6), (parse(rec.frame(i)) for i in
                                                                  range(len(rec.poses))))}
    assert all(same_maps(maps[tuple(np.round(p, 6))], m)
               for p, m in zip(ds.train.poses, ds.train.maps))
    places = ds.places
    clf = classifiers.fit("histogram", ds.train.maps, ds.train.y, places.n_classes)
    robot = Robot(rec, places, clf, RRPF(rec, places, 500, seed=0),
                  NNQPlanner(len(TABLE1_ACTIONS), places.n_classes, seed=0), None,
                  TABLE1_ACTIONS)
    recorded = {tuple(p) for p in np.round(rec.poses, 6)}
    for mode in MODES:
        for i, start in enumerate(rec.sample_free_poses(5, np.random.default_rng(7))):
            res = robot.episode(start, mode, np.random.default_rng([i, 1]), learn=mode == "active")
            assert len(res.cycles) == (1 if mode == "single" else 4)
            assert all(tuple(np.round(c.pose, 6)) in recorded for c in res.cycles)
            assert all(c.true_class == places.classify(c.pose)[0] for c in res.cycles)


def test_free_space_from_positions_when_there_is_no_free_map(recording, tmp_path):
    out = tmp_path / "nofree"
    shutil.copytree(recording, out)
    meta = json.loads((out / "meta.json").read_text())
    for k in ("free_map", "free_origin", "free_resolution_m"):
        meta.pop(k)
    (out / "meta.json").write_text(json.dumps(meta))
    rec = workspace.load(str(out))
    x0, y0, inv, nx, ny = rec.raster_grid
    iy, ix = np.nonzero(rec.free_map)
    centres = np.column_stack([x0 + (ix + 0.5) / inv, y0 + (iy + 0.5) / inv])
    d = np.abs(centres[:, None, :] - rec._positions[None]).max(axis=2).min(axis=1)
    assert (d <= 0.5).all()                          # every free cell within half a step
    assert rec.is_free(rec.poses[:, 0], rec.poses[:, 1]).all()
    near = rec._positions[:, None, :] + np.array([[dx, dy] for dx in (-0.45, 0.45)
                                                  for dy in (-0.45, 0.45)])[None]
    assert rec.is_free(near[..., 0].ravel(), near[..., 1].ravel()).all()   # and all of them
    assert GridPlaces(rec).classify(rec.poses).min() >= 0


def test_label_spaces_ade20k_mpcat40_and_custom(tmp_path):
    table = frames.label_table("mpcat40")
    assert table[1] == LABEL_ID["wall"] and table[17] == LABEL_ID["ceiling"]
    assert table[22] == LABEL_ID["tv"] and table[37] == LABEL_ID["other"]
    ade = frames.label_table("ade20k150")
    assert ade[58] == LABEL_ID["door"] and ade[33] == LABEL_ID["table"] and ade[143] == 8
    custom = frames.label_table({"7": "bed", "1000": "wall"})
    assert custom[7] == LABEL_ID["bed"] and custom[1000] == LABEL_ID["wall"]
    assert custom[8] == 255
    np.save(tmp_path / "f.npy", np.full((64, 48), 1000, np.uint16))
    assert (frames.read_frame(str(tmp_path / "f.npy"), custom) == LABEL_ID["wall"]).all()
    assert frames.read_frame(str(tmp_path / "f.npy"), custom).shape == (256, 256)


def _broken(recording, tmp_path, how):
    out = tmp_path / how
    shutil.copytree(recording, out)
    meta = json.loads((out / "meta.json").read_text())
    poses = (out / "poses.csv").read_text().splitlines()
    first = out / "frames" / "000000.png"
    if how == "missing":
        first.unlink()
    elif how == "extra":
        shutil.copy(first, out / "frames" / "999999.png")
    elif how == "bad-row":
        poses[3] = "000002,1.5,not-a-number,90"
        (out / "poses.csv").write_text("\n".join(poses) + "\n")
    elif how == "dtype":
        first.unlink()
        np.save(out / "frames" / "000000.npy", np.zeros((256, 256), np.float32))
    elif how == "labels":
        meta["labels"] = "coco"
    elif how == "all-other":                 # 10 % of the frames blank: more than 5 %
        for i in range(0, len(poses) - 1, 10):
            cv2.imwrite(str(out / "frames" / f"{i:06d}.png"),
                        np.full((256, 256), LABEL_ID["other"], np.uint8))
    elif how == "uncovered":
        meta["labels"] = {str(i): "wall" for i in range(8)}
    (out / "meta.json").write_text(json.dumps(meta))
    return str(out)


@pytest.mark.parametrize("how, says", [
    ("missing", "1 frame(s) missing: 000000"), ("extra", "not in poses.csv: 999999"),
    ("bad-row", "poses.csv line 4"), ("dtype", "8- or 16-bit"),
    ("labels", "unknown label space 'coco'"), ("all-other", "hold nothing but \"other\""),
    ("uncovered", "are not in the recording's label space")])
def test_a_bad_recording_is_one_line_and_leaves_no_dataset(recording, tmp_path, capsys, how,
                                                           says):
    folder = _broken(recording, tmp_path, how)
    root = tmp_path / "data"
    code = main(["dataset", "--frames", folder, "--root", str(root)])
    err = capsys.readouterr().err
    said = [ln for ln in err.splitlines() if ln.strip() and "view/s" not in ln]   # bars
    assert code == 2 and len(said) == 1 and said[0].startswith("egoloc dataset: error: ")
    assert says in said[0] and "Traceback" not in err
    assert not root.exists() or not any(f for _, _, f in os.walk(root))


def test_export_refuses_an_existing_folder_and_a_bad_lattice(recording, tmp_path, capsys):
    assert main(["export", "ws806", "--out", recording]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["export", "ws806", "--out", str(tmp_path / "x"), "--lattice", "0"]) == 2
    assert "a lattice needs a step" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and os.listdir(tmp_path) == []


@pytest.mark.slow
def test_the_commands_run_a_recording_end_to_end(tmp_path, monkeypatch, capsys):
    """export -> reproduce --quick (dataset, both classifiers, single-view evaluation, planner,
    all three modes) -> episode, on a 1 m lattice of ws806, in a scratch folder."""
    monkeypatch.chdir(tmp_path)
    assert main(["export", "ws806", "--out", "rec", "--lattice", "1", "--noise", "1"]) == 0
    assert main(["reproduce", "--quick", "--jobs", "1", "--workspaces", "rec",
                 "--out", "t1"]) == 0
    metrics = json.loads((tmp_path / "t1" / "metrics.json").read_text())["top1"]
    for clf in ("gcn", "histogram"):
        for mode in ("active", "passive", "single"):
            assert metrics[clf][mode]["rec"]["n"] == 100
    trained = json.loads(next((tmp_path / "runs" / "train-quick").glob("rec-rec-*-gcn"))
                         .joinpath("metrics.json").read_text())
    assert trained["n_train"] + trained["n_test"] == len(workspace.load("rec").poses)
    capsys.readouterr()
    assert main(["episode", "rec", "--mode", "active", "--table1", "t1", "--runs",
                 "runs/train-quick", "--viz", "ep.png"]) == 0
    assert "reward" in capsys.readouterr().out and (tmp_path / "ep.png").stat().st_size > 0
