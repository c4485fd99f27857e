"""Bad input and damaged files, as a new user meets them: each case is one line on stderr and a
non-zero exit (or works), nothing half-written is left, and no result is replaced by a run
with other settings unless --force."""
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from egoloc import classifiers, dataset
from egoloc.cli import main
from egoloc.experiments.common import planner_path, planner_provenance
from egoloc.fileio import atomic, read_npz, write_npz
from egoloc.planners import NNQPlanner

SMALL = ["--train", "200", "--test", "50", "--epochs", "1"]


def run_cli(capsys, argv):
    """(exit code, stderr lines) of one egoloc command run in this process."""
    code = main(argv)
    return code, capsys.readouterr().err.strip().splitlines()


def files_under(root):
    return sorted(os.path.relpath(os.path.join(d, f), root)
                  for d, _, fs in os.walk(root) for f in fs)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Tiny GCN and histogram classifiers of ws806 (and their dataset) in a scratch folder."""
    root = tmp_path_factory.mktemp("trained")
    for clf in ("gcn", "histogram"):
        assert main(["train", "ws806", "--classifier", clf, *SMALL, "--runs",
                     str(root / "runs"), "--root", str(root / "data")]) == 0
    return root


@pytest.fixture
def work(trained, tmp_path):
    """A private copy of the trained folder."""
    shutil.copytree(trained, tmp_path / "w")
    return tmp_path / "w"


def one_line(code, err, *words):
    assert code != 0 and len(err) == 1, err
    for w in words:
        assert w in err[0], err[0]


def test_damaged_gcn_is_refused(work, capsys):
    """The issue's recipe (14 bytes overwritten inside the model) and a rewritten file whose
    weights no longer match its checksum."""
    path = classifiers.model_path("ws806", "gcn", root=str(work / "runs"))
    good = open(path, "rb").read()
    with open(path, "r+b") as f:
        f.seek(len(good) // 2)
        f.write(b"garbagegarbage")
    argv = ["episode", "ws806", "--mode", "single", "--runs", str(work / "runs")]
    one_line(*run_cli(capsys, argv), path, "damaged", "egoloc train ws806 --classifier gcn")
    with open(path, "wb") as f:
        f.write(good)
    arrays, meta = read_npz(path, "classifier/gcn", 2, "x")
    arrays["state.head.bias"][0] = 1.08e24
    with open(path, "wb") as f:
        np.savez(f, __meta__=np.array(json.dumps(meta)), **arrays)
    one_line(*run_cli(capsys, argv), "checksum mismatch")


@pytest.mark.parametrize("kind", ["histogram", "planner"])
def test_truncated_model_or_planner_is_refused(work, capsys, kind):
    if kind == "histogram":
        path = classifiers.model_path("ws806", "histogram", root=str(work / "runs"))
        argv = ["episode", "ws806", "--mode", "single", "--classifier", "histogram"]
    else:
        clf = classifiers.load("ws806", "gcn", root=str(work / "runs"))
        path = planner_path(str(work / "t1"), "ws806", "gcn")
        NNQPlanner(9, 336).save(path, planner_provenance("ws806", clf))
        argv = ["episode", "ws806", "--table1", str(work / "t1")]
    data = open(path, "rb").read()
    open(path, "wb").write(data[: len(data) // 2])
    one_line(*run_cli(capsys, argv + ["--runs", str(work / "runs")]), "damaged")


def test_foreign_and_malformed_datasets_are_refused(work, capsys):
    """A ws801 dataset under ws806's name, and arrays whose offsets point past their data
    (with a valid checksum, as a buggy writer would leave them)."""
    cfg806 = dataset.DatasetConfig("ws806", 200, 50)
    cfg801 = dataset.DatasetConfig("ws801", 200, 50)
    root = str(work / "data")
    assert main(["dataset", "ws801", "--train", "200", "--test", "50", "--root", root]) == 0
    capsys.readouterr()
    target = dataset.path_for(cfg806, root)
    shutil.copy(dataset.path_for(cfg801, root), target)
    argv = ["train", "ws806", *SMALL, "--runs", str(work / "runs2"), "--root", root]
    one_line(*run_cli(capsys, argv), target, "workspace='ws801', not 'ws806'")
    assert not os.path.exists(work / "runs2" / "ws806-gcn" / "model.npz")
    arrays, meta = read_npz(dataset.path_for(cfg801, root), "dataset", 2, "x")
    arrays["train_node_ptr"][5] += 10_000
    write_npz(target, "dataset", 2, {**meta["config"], "dataset": dict(
        meta["config"]["dataset"], workspace="ws806")}, arrays)
    one_line(*run_cli(capsys, argv), "node_ptr is not a valid offset array")


@pytest.mark.parametrize("argv, words", [
    (["render", "ws801", "--pose", "5", "3", "90", "-o", "/tmp"], ["is a folder"]),
    (["render", "ws801", "--pose", "5", "3", "nan"], ["finite"]),
    (["render", "ws801", "--pose", "5", "3", "90", "-o", ""], ["no file name"]),
    (["render", "ws801", "--pose", "5", "3", "90", "--noise", "1e9"], ["level in 0..4"]),
    (["dataset", "ws801", "--train", "99999999999999999999"], ["1..1,000,000"]),
    (["episode", "ws806", "--seed", "100000000000"], ["0..999,999"]),
    (["train", "ws806", "--runs", "/proc/egoloc-test"], ["cannot write"]),
])
def test_bad_arguments_and_paths_are_one_line(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    one_line(*run_cli(capsys, argv), *words)
    assert files_under(tmp_path) == []                   # nothing written, no temporary file


def test_root_that_is_a_file_is_refused_before_any_work(capsys, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    one_line(*run_cli(capsys, ["dataset", "ws801", "--root", str(afile)]), "is a file")
    one_line(*run_cli(capsys, ["train", "ws801", "--root", str(afile / "sub"),
                               "--runs", str(tmp_path / "r")]), "cannot write")
    assert not os.path.exists(tmp_path / "r" / "ws801-gcn" / "model.npz")


def test_broken_table1_config_is_one_line(work, capsys):
    (work / "t1").mkdir()
    for text in ("{not json", "[1, 2]", '{"no_such_field": 1}'):
        (work / "t1" / "config.json").write_text(text)
        one_line(*run_cli(capsys, ["episode", "ws806", "--mode", "single", "--runs",
                                   str(work / "runs"), "--table1", str(work / "t1")]),
                 "not a Table 1 config")


def test_episode_index_beyond_the_run_is_refused(work, capsys):
    one_line(*run_cli(capsys, ["episode", "ws806", "--mode", "single", "--seed", "1000",
                               "--runs", str(work / "runs")]), "0..999")


def test_study_checks_every_planner_before_any_work(work, capsys):
    t1 = work / "t1"
    clf = classifiers.load("ws806", "gcn", root=str(work / "runs"))
    NNQPlanner(9, 336).save(planner_path(str(t1), "ws806", "gcn"),
                            planner_provenance("ws806", clf))
    bad = planner_path(str(t1), "ws806", "histogram")
    open(bad, "wb").write(b"not a planner")
    t0 = time.perf_counter()
    one_line(*run_cli(capsys, ["study", "ws806", "--runs", str(work / "runs"), "--table1",
                               str(t1), "--out", str(work / "study")]), bad, "damaged")
    assert time.perf_counter() - t0 < 20 and not os.path.exists(work / "study" / "study.md")


def test_planner_of_a_retrained_classifier_is_refused(work, capsys):
    runs, t1 = str(work / "runs"), str(work / "t1")
    clf = classifiers.load("ws806", "gcn", root=runs)
    NNQPlanner(9, 336).save(planner_path(t1, "ws806", "gcn"), planner_provenance("ws806", clf))
    argv = ["episode", "ws806", "--runs", runs, "--table1", t1]
    assert main(argv) == 0
    capsys.readouterr()
    retrain = ["train", "ws806", "--train", "250", "--test", "50", "--epochs", "1",
               "--runs", runs, "--root", str(work / "data")]
    one_line(*run_cli(capsys, retrain), "other settings", "n_train=200", "--force")
    assert main(retrain + ["--force"]) == 0
    capsys.readouterr()
    one_line(*run_cli(capsys, argv), "classifier_checksum", "make reproduce")


def test_smoke_walk_does_not_replace_a_walk_of_other_settings(work, capsys):
    out = str(work / "walk")
    base = ["longterm", "ws806", "--classifier", "histogram", "--runs", str(work / "runs"),
            "--out", out]
    assert main(base + ["--train-episodes", "52", "--eval-episodes", "3"]) == 0
    said = capsys.readouterr()
    assert "at the pace of the first 50, about" in said.err + said.out
    before = open(os.path.join(out, "episodes.csv")).read()
    one_line(*run_cli(capsys, base + ["--train-episodes", "5", "--eval-episodes", "5"]),
             "n_train_episodes=52 (now 5)", "--force")
    assert open(os.path.join(out, "episodes.csv")).read() == before
    assert main(base + ["--train-episodes", "5", "--eval-episodes", "5", "--force"]) == 0
    assert open(os.path.join(out, "episodes.csv")).read() != before


def test_concurrent_writers_and_failures_leave_no_temporary_files(tmp_path):
    target = tmp_path / "view.png"
    payloads = [bytes([i]) * 100_000 for i in range(6)]
    errors = []

    def write(p):
        try:
            with atomic(target) as tmp, open(tmp, "wb") as f:
                f.write(p)
        except Exception as e:        # noqa: BLE001 - recorded for the assertion
            errors.append(e)
    threads = [threading.Thread(target=write, args=(p,)) for p in payloads]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == [] and target.read_bytes() in payloads
    with pytest.raises(RuntimeError):
        with atomic(target) as tmp, open(tmp, "wb") as f:
            f.write(b"half")
            raise RuntimeError("crash while writing")
    assert files_under(tmp_path) == ["view.png"] and target.read_bytes() in payloads


def test_ctrl_c_during_a_dataset_build_is_one_line_and_leaves_nothing(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # SIGINT back to its default in the child: a suite started in the background of a
    # non-interactive shell inherits it ignored, and Python then raises no KeyboardInterrupt
    proc = subprocess.Popen([sys.executable, "-m", "egoloc", "dataset", "ws801", "--train",
                             "200000", "--root", str(tmp_path)], stderr=subprocess.PIPE,
                            stdout=subprocess.PIPE, env=env, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    # wait until the bar shows a finished chunk: the kernels are compiled by then (a Ctrl-C
    # that lands inside Numba's compiler callbacks is swallowed there, see the notes)
    deadline = time.time() + 180
    seen = ""
    while not re.search(r"\b[1-9]\d{3,}/202000", seen) and time.time() < deadline:   # train + test views
        seen += proc.stderr.read(1)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    lines = [line for line in err.replace("\r", "\n").splitlines()
             if line.strip() and "view" not in line]
    assert proc.returncode == 130, err[-2000:]
    assert lines == ["egoloc dataset: interrupted; no half-written file was kept"], lines
    assert files_under(tmp_path) == []


def test_ctrl_c_wrapped_by_numba_is_still_an_interrupt(monkeypatch, capsys):
    # what CI met: a Ctrl-C while a kernel boxes its returned array surfaces as a SystemError
    # caused by another SystemError caused by the KeyboardInterrupt
    def interrupted_twice(args):
        try:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as e:
                raise SystemError("_numba_unpickle returned a result with an exception set") from e
        except SystemError as e:
            raise SystemError("CPUDispatcher returned a result with an exception set") from e

    def other_system_error(args):
        raise SystemError("not an interrupt")

    monkeypatch.setattr("egoloc.cli.cmd_demo", interrupted_twice)
    assert run_cli(capsys, ["demo"]) == (130, ["egoloc demo: interrupted; no half-written "
                                                "file was kept"])
    def cyclic(args):                      # an explicit cause closing a cycle
        a, b = SystemError("a"), SystemError("b")
        a.__cause__, b.__cause__ = b, a
        raise a

    monkeypatch.setattr("egoloc.cli.cmd_demo", cyclic)
    with pytest.raises(SystemError, match="a"):
        main(["demo"])
    monkeypatch.setattr("egoloc.cli.cmd_demo", other_system_error)
    with pytest.raises(SystemError, match="not an interrupt"):
        main(["demo"])


def test_damaged_results_config_and_artifact_header_are_one_line(work, capsys):
    out = work / "walk"
    out.mkdir()
    (out / "config.json").write_text("[1, 2]")
    one_line(*run_cli(capsys, ["longterm", "ws806", "--classifier", "histogram", "--runs",
                               str(work / "runs"), "--out", str(out)]), "damaged", "--force")
    path = classifiers.model_path("ws806", "histogram", root=str(work / "runs"))
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["__meta__"] = np.array("[1]")
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    one_line(*run_cli(capsys, ["episode", "ws806", "--mode", "single", "--classifier",
                               "histogram", "--runs", str(work / "runs")]), "damaged")


def test_written_files_have_the_usual_permissions(tmp_path):
    from egoloc.fileio import write_text
    write_text(tmp_path / "a.txt", "x")
    with open(tmp_path / "b.txt", "w") as f:                # what a plain open() gives
        f.write("x")
    mode = lambda name: os.stat(tmp_path / name).st_mode & 0o777
    assert mode("a.txt") == mode("b.txt") and mode("a.txt") & 0o044   # readable by others
