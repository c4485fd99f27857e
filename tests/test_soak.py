"""The soak's checks catch what they look for; a small soak runs clean and its fresh process
times the very cycles the soak times; every entry point limits its thread pools."""
import os

import numpy as np
import pytest

from egoloc import classifiers
from egoloc.experiments import soak


@pytest.fixture(scope="module")
def runs_root(presets, perceived_histogram, tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    _, clf = perceived_histogram(presets["ws806"], 300)
    path = classifiers.model_path("ws806", "histogram", root=str(root))
    os.makedirs(os.path.dirname(path))
    clf.save(path, classifiers.provenance("ws806", "grid", "none"))
    return str(root)


def _config(**kw):
    base = dict(workspace="ws806", classifier="histogram", n_actions=300, n_particles=500,
                warmup_episodes=5, check_every=10, n_moments=2, probe_episodes=2)
    return soak.SoakConfig(**{**base, **kw})


def test_the_checks_count_particles_in_walls_drives_through_them_and_nan(runs_root):
    cfg = _config()
    robot = soak.robot_of(cfg, runs_root)
    ws, pf = robot.ws, robot.pf
    pf.reset(np.random.default_rng(0))
    before = pf._particles[:2].copy()
    assert soak._check(robot, before) == {"particles_off_free": 0,
                                               "drives_through_walls": 0, "not_finite": 0,
                                               "dead_filters": 0}
    # a wall-crossing segment of at most 1.2 m, found by dense sampling
    rng = np.random.default_rng(1)
    free = ws.sample_free_poses(4000, rng)[:, :2]
    t = np.linspace(0, 1, 400)[:, None]
    for p, q in zip(free[::2], free[1::2]):
        if 0.3 < np.hypot(*(q - p)) < 1.2 and not ws.is_free(*(p + t * (q - p)).T).all():
            break
    else:
        pytest.fail("no wall-crossing segment found")
    x0, y0, inv_res, nx, ny = ws.raster_grid
    iy, ix = np.argwhere(~ws.free_map)[0]
    wall = (x0 + (ix + 0.5) / inv_res, y0 + (iy + 0.5) / inv_res)
    alive = np.flatnonzero(pf._cls >= 0)
    before[:, alive[0]] = p
    pf._particles[:2, alive[0]] = q
    pf._particles[0, alive[1:4]], pf._particles[1, alive[1:4]] = wall
    pf._particles[0, alive[4]] = np.nan
    counts = soak._check(robot, before)
    assert counts["drives_through_walls"] >= 1
    assert counts["particles_off_free"] == 3 + 1        # the NaN one is on no free cell
    assert counts["not_finite"] >= 1
    pf._cls[:] = -1
    assert soak._check(robot, before)["dead_filters"] == 1


def test_a_small_soak_runs_clean_and_the_fresh_process_times_the_same_cycles(runs_root,
                                                                             tmp_path):
    cfg = _config()
    out = str(tmp_path / "soak")
    m = soak.run(cfg, ("robot",), out, runs_root, progress=False)["robot"]
    assert m["n_actions"] == 300 and m["n_checks"] == 30
    # 40 views a segment, a kidnapping at view 20: seven whole segments, then 20 views
    assert m["segments"] == 8 and m["kidnappings"] == 7
    for k in ("particles_off_free", "drives_through_walls", "not_finite", "robot_off_free"):
        assert m[k] == 0
    assert m["same_outcomes_every_moment"]          # the spawned process: the same episodes
    assert len(m["probe_over_fresh"]) == 2 and all(r > 0 for r in m["probe_over_fresh"])
    assert m["resident_first_mb"] > 50
    assert not os.path.exists(os.path.join(out, "planner.npz"))
    assert os.path.exists(os.path.join(out, "soak.png"))
    text = open(os.path.join(out, "soak.md")).read()
    assert "| the same cycles in both processes | yes |" in text
    # a rerun skips the part that is done
    again = soak.run(cfg, ("robot",), out, runs_root, progress=False)["robot"]
    assert again == m


def test_the_probe_is_the_same_episodes_whatever_the_robot_did_before(runs_root):
    cfg = _config()
    robot = soak.robot_of(cfg, runs_root)
    _, first = soak.probe(robot, cfg)
    robot.episode(robot.ws.sample_free_poses(1, np.random.default_rng(5))[0], "passive",
                  np.random.default_rng(6))
    _, second = soak.probe(robot, cfg)
    assert first == second and len(first) == cfg.probe_episodes


def test_limit_threads_sets_torch_and_blas_and_refuses_a_bad_count(monkeypatch):
    import torch
    from threadpoolctl import threadpool_info
    from egoloc.jobs import THREADS_ENV, limit_threads
    monkeypatch.setenv(THREADS_ENV, "2")
    assert limit_threads() == 2 and torch.get_num_threads() == 2
    assert {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"} == {2}
    monkeypatch.delenv(THREADS_ENV)
    assert limit_threads() == 1 and torch.get_num_threads() == 1
    assert {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"} == {1}
    for bad in ("0", "two"):
        monkeypatch.setenv(THREADS_ENV, bad)
        with pytest.raises(ValueError, match="EGOLOC_THREADS must be a whole number"):
            limit_threads()


def test_a_bad_thread_count_is_one_line_from_the_program(monkeypatch, capsys):
    from egoloc import cli
    monkeypatch.setenv("EGOLOC_THREADS", "-1")
    assert cli.main(["workspace", "show", "ws806", "-o", "/nonexistent/x.png"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "EGOLOC_THREADS must be a whole number >= 1" in err


def test_the_soak_refuses_impossible_settings():
    with pytest.raises(ValueError, match="kidnap_at"):
        _config(kidnap_at=40)
    with pytest.raises(ValueError, match="n_moments"):
        _config(n_moments=1)
