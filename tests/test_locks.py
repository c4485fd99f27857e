"""One command per output folder (egoloc.locks): a second command that needs a folder a live
one is writing names it in one line and waits for it, then reuses what it finished; with
--no-wait it stops at once; a lock left by a killed command is taken over."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from egoloc import dataset, locks
from egoloc.cli import main

# a command that holds the locks of the folders it is given (building a tiny dataset in the
# first, or training a tiny classifier there, when asked), says "ready", and lets them go
# when a line comes on its stdin
HOLDER = """\
import os, sys
from egoloc import dataset, locks
with locks.scope():
    locks.claim_all(sys.argv[2:])
    if sys.argv[1] == "build":
        dataset.get(dataset.DatasetConfig("ws806", 20, 10), root=os.path.dirname(sys.argv[2]),
                    progress=False)
    if sys.argv[1] == "train":
        from egoloc.experiments import train
        train.run(train.TrainConfig("ws806", "histogram", n_train=20, n_test=10),
                  root=os.path.dirname(sys.argv[2]), data_root=sys.argv[3], progress=False)
    print("ready", flush=True)
    sys.stdin.readline()
"""
TINY = ["--train", "20", "--test", "10"]


def _env():
    return dict(os.environ, PYTHONUNBUFFERED="1", EGOLOC_NO_WAIT="")


@pytest.fixture
def holder(tmp_path):
    """start(mode, *folders): a holder process, once it holds them (killed at the end)."""
    script = tmp_path / "holder.py"
    script.write_text(HOLDER)
    procs = []

    def start(mode, *folders):
        proc = subprocess.Popen([sys.executable, str(script), mode, *map(str, folders)],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                env=_env())
        procs.append(proc)
        assert proc.stdout.readline().strip() == "ready"
        return proc
    yield start
    for proc in procs:
        proc.kill()
        proc.wait()


def _egoloc(*argv):
    return subprocess.Popen([sys.executable, "-m", "egoloc", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_env())


def test_a_second_dataset_build_waits_for_the_first_then_reuses_it(holder, tmp_path):
    data = tmp_path / "data"
    first = holder("build", data / "ws806")       # it has built the dataset and holds it
    argv = ["dataset", "ws806", *TINY, "--root", str(data), "--jobs", "1"]
    t0 = time.perf_counter()
    refused = _egoloc(*argv, "--no-wait")
    out, err = refused.communicate(timeout=60)
    assert refused.returncode == 2 and out == "" and time.perf_counter() - t0 < 20
    [line] = err.strip().splitlines()
    assert line.startswith("egoloc dataset: error: dataset folder ") and "--no-wait" in line
    assert f"pid {first.pid} " in line and "holder.py build" in line, line
    second = _egoloc(*argv)
    said = second.stderr.readline()               # the one line, before it waits
    assert said.startswith(f"egoloc: dataset folder {data / 'ws806'} is in use by pid "
                           f"{first.pid} ") and "holder.py build" in said, said
    assert "waiting for it to finish" in said
    time.sleep(1.0)
    assert second.poll() is None                   # still waiting
    first.stdin.write("go\n")
    first.stdin.flush()
    assert first.wait(timeout=30) == 0
    out, err = second.communicate(timeout=60)
    assert second.returncode == 0, err
    made = dataset.path_for(dataset.DatasetConfig("ws806", 20, 10), str(data))
    assert out.startswith(f"reused {made}")
    assert os.listdir(data / "ws806") == [os.path.basename(made)]   # no lock file left


def test_a_second_training_waits_for_the_first_and_returns_its_classifier(holder, tmp_path):
    runs, data = tmp_path / "runs", tmp_path / "data"
    folder = runs / "ws806-histogram"
    first = holder("train", folder, data)          # it has trained the classifier there
    model = folder / "model.npz"
    stamp = model.stat().st_mtime_ns
    second = _egoloc("train", "ws806", "--classifier", "histogram", *TINY, "--runs", str(runs),
                     "--root", str(data))
    said = second.stderr.readline()
    assert said.startswith(f"egoloc: folder {folder} is in use by pid {first.pid} "), said
    assert "holder.py train" in said
    first.stdin.write("go\n")
    first.stdin.flush()
    out, err = second.communicate(timeout=60)
    assert second.returncode == 0 and "top-1" in out and f"-> {folder}/" in out, err
    assert model.stat().st_mtime_ns == stamp      # the first's classifier, not retrained
    assert sorted(os.listdir(folder)) == ["config.json", "metrics.json", "model.npz"]


@pytest.mark.parametrize("argv, folder", [
    (["reproduce", "--quick", "--workspaces", "ws806", "--out", "t1", "--jobs", "1"], "t1"),
    (["train", "ws806", *TINY, "--runs", "runs", "--root", "data"], "runs/ws806-gcn"),
    (["dataset", "ws806", *TINY, "--root", "data", "--jobs", "1"], "data/ws806"),
])
def test_no_wait_refuses_a_busy_folder_before_any_work(argv, folder, holder, tmp_path,
                                                       capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    first = holder("hold", tmp_path / folder)
    t0 = time.perf_counter()
    assert main(argv + ["--no-wait"]) == 2
    [line] = capsys.readouterr().err.strip().splitlines()
    assert f"{folder} is in use by pid {first.pid} " in line and "holder.py hold" in line
    assert line.endswith("not waiting (--no-wait): run it again once that has finished")
    assert time.perf_counter() - t0 < 10
    written = [os.path.relpath(os.path.join(d, f), tmp_path)
               for d, _, fs in os.walk(tmp_path) for f in fs]
    assert sorted(written) == sorted(["holder.py", os.path.join(folder, locks.LOCK_NAME)])
    assert locks.held() == []                      # what it had taken, it gave back
    monkeypatch.setenv(locks.NO_WAIT_ENV, "1")     # the variable does the same
    assert main(argv) == 2 and "not waiting" in capsys.readouterr().err


def test_a_lock_left_by_a_killed_command_is_taken_over(holder, tmp_path, capsys):
    folder = tmp_path / "t1"
    first = holder("hold", folder)
    lock = folder / locks.LOCK_NAME
    assert json.loads(lock.read_text())["pid"] == first.pid
    first.send_signal(signal.SIGKILL)
    first.wait(timeout=10)
    assert lock.exists()                           # left behind, unlocked by the kernel
    with locks.waiting(False), locks.scope():
        assert locks.claim(folder)                 # no FolderBusy: taken over at once
        owner = json.loads(lock.read_text())
        assert owner["pid"] == os.getpid() and owner["command"]
    assert not lock.exists() and capsys.readouterr().err == ""


def test_locks_are_reentrant_scoped_and_not_taken_in_jobs(tmp_path, monkeypatch):
    from egoloc import jobs
    a, b = tmp_path / "a", tmp_path / "b"
    with locks.scope():
        assert locks.claim(a) and not locks.claim(a)         # held: nothing more
        with locks.scope():                                   # nested: kept at its end
            locks.claim_all([b, a])
        assert locks.held() == sorted(map(os.path.realpath, (a, b)))
        with locks.holding(tmp_path / "c"):
            assert (tmp_path / "c" / locks.LOCK_NAME).exists()
        assert not (tmp_path / "c" / locks.LOCK_NAME).exists()   # for the block only
    assert locks.held() == [] and not (a / locks.LOCK_NAME).exists()
    monkeypatch.setattr(jobs, "_in_job", True)    # a job: its command holds the folders
    with locks.scope():
        assert not locks.claim(a) and locks.held() == []


def test_two_reproduces_on_one_folder_the_second_waits_and_reuses_the_first_run(tmp_path):
    """Two real `egoloc reproduce --quick` on one checkout: the second names the first,
    waits, runs no job of its own and prints the first's Table 1 from the very files the
    first wrote."""
    argv = [sys.executable, "-m", "egoloc", "reproduce", "--quick", "--workspaces", "ws806",
            "--jobs", "1"]
    run = lambda: subprocess.Popen(argv, cwd=tmp_path, stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True, env=_env())
    lock = tmp_path / "runs" / "table1-quick" / locks.LOCK_NAME
    first = run()
    deadline = time.time() + 120
    while not (lock.exists() and f'"pid": {first.pid}' in lock.read_text()):
        assert first.poll() is None and time.time() < deadline, first.communicate()
        time.sleep(0.2)
    second = run()
    out1, err1 = first.communicate(timeout=600)
    folder = tmp_path / "runs" / "table1-quick"
    files = lambda: {p.name: p.stat().st_mtime_ns for p in folder.iterdir()
                     if p.name != locks.LOCK_NAME}
    written = files()
    out2, err2 = second.communicate(timeout=600)
    assert first.returncode == 0 and second.returncode == 0, err1[-2000:] + err2[-2000:]
    said = err2.splitlines()[0]
    assert said.startswith(f"egoloc: folder runs/table1-quick is in use by pid {first.pid} ")
    assert "waiting for it to finish" in said
    assert "test episodes" in err1 and "test episodes" not in err2    # no job of its own
    assert "classifiers and planners" not in err2
    assert out2 == out1 and "# Table 1" in out1
    # the second rewrote nothing: every file is the first's, and no lock is left
    assert files() == written and "metrics.json" in written
    assert not lock.exists()
