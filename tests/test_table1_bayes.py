"""Table 1 with the Bayesian particle filter (``--filter bayes``): every row on a tiny config,
paired with an RRPF run of the same config, its temperature fit on validation views only."""
import json
import math
from dataclasses import asdict, replace

import numpy as np
import pytest

from egoloc import dataset, streams
from egoloc.experiments import common, table1, table1_temperature
from egoloc.experiments.table1_config import ROW_NAMES
from egoloc.fileio import ArtifactError
from egoloc.jobs import Runner

TINY = table1.Table1Config(workspaces=("ws806",), n_train_views=900, n_test_views=100,
                           n_train_episodes=20, n_test_episodes=24, n_particles=400,
                           n_val_episodes=4, n_check_episodes=8)
BAYES = replace(TINY, filter="bayes", n_temperature_views=80)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The TINY Table 1 with the RRPF, then with the Bayes filter on the same classifiers,
    paired with the first."""
    mp = pytest.MonkeyPatch()
    mp.setattr(dataset, "JOB_BLOCKS", 1)
    root = tmp_path_factory.mktemp("bayes")
    paths = dict(data_root=str(root / "data"), runs_root=str(root / "train"), runner=Runner(1))
    table1.run(TINY, out=str(root / "rrpf"), **paths)
    table1.run(BAYES, out=str(root / "bayes"), rrpf_dir=str(root / "rrpf"), **paths)
    yield root
    mp.undo()


def test_the_bayes_run_has_every_row_of_both_classifiers(runs):
    out = runs / "bayes"
    assert json.loads((out / "config.json").read_text())["filter"] == "bayes"
    saved = json.loads((out / "metrics.json").read_text())
    for clf in TINY.classifiers:
        for mode in TINY.modes:
            assert saved["top1"][clf][mode]["ws806"]["n"] == TINY.n_test_episodes, (clf, mode)
    text = (out / "table1.md").read_text()
    assert "Bayesian particle filter" in text
    for name in ("GCN", "sem. histo."):
        for mode in TINY.modes:
            assert f"| {name} | {ROW_NAMES[mode]} |" in text
    # the temperature of each classifier, recorded beside the planners and in metrics.json
    temps = {t["classifier"]: t for t in saved["jobs"]["temperature"]}
    assert sorted(temps) == sorted(TINY.classifiers)
    for clf, t in temps.items():
        assert 0 < t["temperature"] < math.inf and 0 < t["n_views"] <= 80
        record = json.loads((out / "planners" / f"ws806-{clf}-temperature.json").read_text())
        assert record["temperature"] == t["temperature"]
        assert record["settings"]["n_temperature_views"] == 80
    # the robot of every row is the Bayes filter at that temperature
    robot = table1.robot_of(BAYES, "ws806", "gcn", str(runs / "train"), str(out))
    assert type(robot.pf).__name__ == "BayesPF"
    assert robot.pf.temperature == temps["gcn"]["temperature"]
    # its planners record the filter: an RRPF planner is never taken for one of its own
    from egoloc.fileio import read_npz
    from egoloc.planners.nnql import FORMAT_VERSION
    cfg = read_npz(str(out / "planners" / "ws806-gcn.npz"), "planner", FORMAT_VERSION, "",
                   {})[1]["config"]
    assert cfg["settings"]["filter"] == "bayes"
    rrpf_cfg = read_npz(str(runs / "rrpf" / "planners" / "ws806-gcn.npz"), "planner",
                        FORMAT_VERSION, "", {})[1]["config"]
    assert "filter" not in rrpf_cfg["settings"]          # an RRPF run's settings as before
    fixed = json.loads((out / "planners" / "ws806-gcn-fixed.json").read_text())
    assert fixed["settings"]["filter"] == "bayes"
    # the RRPF run records no temperature and reports no pairing
    rrpf = json.loads((runs / "rrpf" / "metrics.json").read_text())
    assert "temperature" not in rrpf["jobs"] and "vs_rrpf" not in rrpf
    assert "temperature fit" not in (runs / "rrpf" / "timing.md").read_text()
    assert "| temperature fit |" in (out / "timing.md").read_text()


def test_the_bayes_run_is_paired_with_the_rrpfs_rows(runs):
    out = runs / "bayes"
    saved = json.loads((out / "metrics.json").read_text())
    pairing = saved["vs_rrpf"]
    assert pairing["folder"] == str(runs / "rrpf")
    mine = table1.load_rows(out / "episodes.csv")
    theirs = table1.load_rows(runs / "rrpf" / "episodes.csv")
    for clf in TINY.classifiers:
        for mode in TINY.modes:
            t = pairing["tests"][clf][mode]["ws806"]
            assert t["n"] == TINY.n_test_episodes
            assert 0.0 <= t["mcnemar_p"] <= 1.0 and math.isfinite(t["mcnemar_p"])

            def won(rows):
                return np.array([int(r["success"]) for r in sorted(
                    (r for r in rows if r["classifier"] == clf and r["mode"] == mode),
                    key=lambda r: int(r["episode"]))], bool)
            a, b = won(mine), won(theirs)
            assert t["difference"] == pytest.approx(100 * (a.mean() - b.mean()))
            assert (t["bayes_only"], t["rrpf_only"]) == (int(np.sum(a & ~b)),
                                                         int(np.sum(~a & b)))
            assert t["mcnemar_p"] == pytest.approx(common.mcnemar_p(a, b))
    text = (out / "table1.md").read_text()
    assert "| GCN | bayes - rrpf, active (paper NNQL) |" in text
    assert "| sem. histo. | bayes - rrpf, single view |" in text
    # rebuilt from its own files, the pairing stays
    table1.rebuild(str(out))
    assert json.loads((out / "metrics.json").read_text())["vs_rrpf"] == pairing


def test_no_pairing_with_an_rrpf_run_of_other_episodes(runs, tmp_path):
    from egoloc.experiments.table1_report import rrpf_pairing
    rows = table1.load_rows(runs / "bayes" / "episodes.csv")
    assert rrpf_pairing(BAYES, rows, str(tmp_path)) is None            # no run there
    other = tmp_path / "other"
    other.mkdir()
    (other / "episodes.csv").write_bytes((runs / "rrpf" / "episodes.csv").read_bytes())
    (other / "config.json").write_text(json.dumps(asdict(replace(TINY, seed=3))))
    assert rrpf_pairing(BAYES, rows, str(other)) is None               # other test episodes
    (other / "config.json").write_text(json.dumps(asdict(BAYES)))
    assert rrpf_pairing(BAYES, rows, str(other)) is None               # not an RRPF run


def test_a_bayes_run_never_takes_an_rrpf_runs_folder(runs):
    with pytest.raises(ArtifactError, match="filter='rrpf'"):
        table1.run(BAYES, out=str(runs / "rrpf"), data_root=str(runs / "data"),
                   runs_root=str(runs / "train"), runner=Runner(1))


def test_a_folder_whose_config_lacks_the_filter_is_an_rrpf_run(tmp_path):
    old = json.loads(json.dumps(asdict(table1.Table1Config.quick())))   # as config.json
    del old["filter"], old["n_temperature_views"]                     # a run made before
    assert common.settings_differ(old, table1.Table1Config.quick()) == []
    assert common.settings_differ(old, replace(table1.Table1Config.quick(),
                                               filter="bayes")) == ["filter"]
    (tmp_path / "config.json").write_text(json.dumps(old))
    assert table1.Table1Config.load(tmp_path / "config.json") == table1.Table1Config.quick()
    with pytest.raises(ValueError, match="filter must be one of rrpf, bayes"):
        table1.Table1Config(filter="kalman")


def test_the_temperature_is_fit_on_validation_views_only(runs, tmp_path, monkeypatch):
    """Every stream the fit draws from is recorded: the validation views' two, never a test
    episode's (or another episode's) nor a dataset's, and no dataset is read."""
    drawn = []
    generator = streams.generator

    def recording(seed, name, *index):
        drawn.append(name)
        return generator(seed, name, *index)
    monkeypatch.setattr(streams, "generator", recording)

    def no_dataset(*args, **kwargs):
        raise AssertionError("the temperature fit read a dataset")
    monkeypatch.setattr(dataset, "get", no_dataset)
    monkeypatch.setattr(dataset, "load", no_dataset, raising=False)
    poses = []
    views = table1_temperature.validation_views

    def spy(robot, cfg):
        scores, truth = views(robot, cfg)
        poses.append(common.start_poses(robot.ws, len(truth), cfg.seed, "temperature_views"))
        return scores, truth
    monkeypatch.setattr(table1_temperature, "validation_views", spy)
    record, _ = table1_temperature.temperature_job(BAYES, "ws806", "histogram",
                                                   str(runs / "train"), str(tmp_path))
    assert {"temperature_views", "temperature_noise"} <= set(drawn)
    episodes = {name for name in streams.STREAMS if name.endswith(("_starts", "_episode"))}
    assert not set(drawn) & (episodes | {"dataset_poses", "dataset_resample", "dataset_noise"})
    monkeypatch.setattr(streams, "generator", generator)
    test_starts = common.start_poses(table1.robot_of(TINY, "ws806", "histogram",
                                                     str(runs / "train")).ws,
                                     BAYES.n_test_episodes, BAYES.seed, "test_starts")
    fit_poses = poses[0]
    assert len(fit_poses) == 80
    assert not (np.abs(fit_poses[:, None, :] - test_starts[None]).max(axis=2) < 1e-9).any()
    # the same temperature as the Bayes run's, recomputed; reused the second time
    saved = json.loads((runs / "bayes" / "planners" / "ws806-histogram-temperature.json")
                       .read_text())
    assert record["temperature"] == saved["temperature"]
    again, seconds = table1_temperature.temperature_job(BAYES, "ws806", "histogram",
                                                        str(runs / "train"), str(tmp_path))
    assert seconds.get("reused") and again["temperature"] == record["temperature"]


def test_reproduce_takes_the_filter(monkeypatch):
    from egoloc import cli
    called = {}

    class Ran(Exception):
        pass

    def run(cfg, out, **kw):
        called.update(cfg=cfg, out=out, **kw)
        raise Ran
    monkeypatch.setattr(table1, "run", run)
    with pytest.raises(Ran):
        table1.main(quick=True, filter="bayes")
    assert called["cfg"].filter == "bayes" and called["out"] == "runs/table1-bayes-quick"
    assert called["rrpf_dir"] == "runs/table1-quick"
    assert called["runs_root"] == "runs/train-quick"
    args = cli.build_parser().parse_args(["reproduce", "--filter", "bayes"])
    assert args.filter == "bayes" and args.func is cli.cmd_reproduce
    assert cli.build_parser().parse_args(["reproduce"]).filter == "rrpf"


def test_the_fit_leaves_out_views_of_classes_the_classifier_never_saw():
    from egoloc.experiments.fusion import fit_temperature, fitted_views, fold_temperatures
    from egoloc.histogram import UNSEEN
    rng = np.random.default_rng(0)
    truth = rng.integers(0, 5, 400)
    scores = rng.normal(0, 1, (400, 5))
    scores[np.arange(400), truth] += 2.0
    scores[:, 4] = UNSEEN                             # a class without training views
    truth[:3] = -1                                    # views outside every class
    keep = fitted_views(scores, truth)
    assert not keep[:3].any() and not keep[truth == 4].any()
    assert keep[(truth >= 0) & (truth != 4)].all()
    t = fit_temperature(scores[keep], truth[keep])
    assert 0.2 < t < 5                                # not the search's bound e^4
    assert fit_temperature(scores, truth) > 50        # what the unseen views would do
    # egoloc fusion's two folds (episodes of 4 views) leave them out too
    folds = fold_temperatures(scores.reshape(100, 4, 5), truth.reshape(100, 4))
    assert all(0.2 < f < 5 for f in folds)


def test_planner_choice_picks_on_one_set_and_tests_on_another(runs, tmp_path):
    """egoloc planner-choice on the TINY Bayes run: the chosen candidate is set A's best;
    set B's fixed action is the run's recorded action replayed on those episodes; a chosen
    Table 1 planner replays its own test row exactly; an RRPF run is refused."""
    from egoloc.episode import TABLE1_ACTIONS
    from egoloc.experiments import planner_choice
    from egoloc.experiments.table1_cells import fixed_path, robot_of
    from egoloc.planners import FixedAction
    choice = planner_choice.ChoiceConfig(("ws806",), "gcn", n_choice=6, n_confirm=8)
    paths = dict(runs_root=str(runs / "train"), data_root=str(runs / "data"),
                 runner=Runner(1))
    text = planner_choice.run(choice, str(runs / "bayes"), out=str(tmp_path / "c"), **paths)
    [r] = json.loads((tmp_path / "c" / "choice.json").read_text())
    assert set(r["set_a"]) == set(planner_choice.CANDIDATES)
    best = max(r["set_a"].values())
    assert r["set_a"][r["chosen"]] == best
    assert r["chosen"] == next(c for c in planner_choice.CANDIDATES if r["set_a"][c] == best)
    robot = robot_of(BAYES, "ws806", "gcn", str(runs / "train"), str(runs / "bayes"))
    action = json.loads(open(fixed_path(str(runs / "bayes"), "ws806", "gcn")).read())["action"]
    assert 0 <= action < len(TABLE1_ACTIONS)
    robot.planner = FixedAction(action)
    starts = common.start_poses(robot.ws, 8, BAYES.seed, "confirm_starts")
    fixed = [robot.episode(starts[i], "active", common.stream(BAYES.seed, "confirm_episode", i),
                           episode_index=i).success for i in range(8)]
    assert r["set_b"]["fixed"] == pytest.approx(100 * np.mean(fixed))
    if r["chosen"] in ("active", "improved", "lookahead"):
        assert r["test_equals_table1_row"] is True
    assert "| ws806 |" in text
    with pytest.raises(ValueError, match="reads a Bayes run"):
        planner_choice.run(choice, str(runs / "rrpf"), out=str(tmp_path / "d"), **paths)
