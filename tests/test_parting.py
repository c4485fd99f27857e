"""The walk's trace is what it digests, two runs of one walk trace alike, and the comparison
names the first viewpoint of each stage that differs."""
import csv
import os
import shutil

import numpy as np
import pytest

from egoloc import classifiers
from egoloc.experiments import longterm, parting


@pytest.fixture(scope="module")
def two_walks(presets, perceived_histogram, tmp_path_factory):
    root = tmp_path_factory.mktemp("parting")
    _, clf = perceived_histogram(presets["ws806"], 300)
    path = classifiers.model_path("ws806", "histogram", root=str(root / "train"))
    os.makedirs(os.path.dirname(path))
    clf.save(path, classifiers.provenance("ws806", "grid", "none"))
    cfg = longterm.LongtermConfig("ws806", "histogram", n_train_episodes=20,
                                  n_eval_episodes=5, n_particles=300)
    outs = []
    for name in ("a", "b"):
        out = str(root / name)
        longterm.run(cfg, out=out, runs_root=str(root / "train"), progress=False, trace=True)
        outs.append(out)
    return outs


def _rows(folder):
    with open(os.path.join(folder, "trace.csv")) as f:
        return list(csv.DictReader(f))


def test_the_trace_digests_the_scores_and_follows_the_viewpoints(two_walks):
    a = two_walks[0]
    rows, scores = _rows(a), np.load(os.path.join(a, "trace_scores.npy"))
    views = list(csv.DictReader(open(os.path.join(a, "viewpoints.csv"))))
    assert len(rows) == len(views) == len(scores) == 4 * 30
    for i in (0, 7, len(rows) - 1):
        assert rows[i]["scores"] == parting.digest(scores[i])
        order = sorted(range(scores.shape[1]), key=lambda c: (-scores[i, c], c))
        assert rows[i]["order"] == parting.digest(np.array(order, np.int64))
        pose = [float(v) for v in rows[i]["pose"].split()]
        assert pose == pytest.approx([float(views[i][k]) for k in ("x", "y", "theta")],
                                     abs=1e-8)
    assert [int(r["action"]) for r in rows[3::4]] == [-1] * 30     # each episode's last view


def test_two_runs_of_one_walk_do_not_part(two_walks):
    result = parting.first_differences(*two_walks)
    assert result["first"] == dict.fromkeys(result["first"])
    assert result["scores_differ_at"] == 0 and result["max_abs_difference"] == 0.0


def test_a_planted_reordering_is_found_where_it_was_planted(two_walks, tmp_path):
    a, b = two_walks
    planted = str(tmp_path / "planted")
    shutil.copytree(b, planted)
    scores = np.load(os.path.join(planted, "trace_scores.npy"))
    rows = _rows(planted)
    k = 37
    top = np.argsort(-scores[k], kind="stable")[:2]
    scores[k - 2, 0] += 1e-9                      # two views earlier: bits differ, order not
    scores[k, top[1]] = scores[k, top[0]] + 1e-6  # the second class passes the first
    np.save(os.path.join(planted, "trace_scores.npy"), scores)
    for i in (k - 2, k):
        order = np.lexsort((np.arange(scores.shape[1]), -scores[i]))
        rows[i].update(scores=parting.digest(scores[i]), order=parting.digest(order))
    rows[k + 1]["action"] = "99"
    with open(os.path.join(planted, "trace.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    result = parting.first_differences(a, planted)
    assert result["first"]["scores"] == k - 2 and result["first"]["order"] == k
    assert result["first"]["action"] == k + 1 and result["first"]["pose"] is None
    assert result["scores_differ_at"] == 2
    assert result["swap"]["rank"] == 0 and result["swap"]["classes"] == [int(top[0]),
                                                                         int(top[1])]
    assert result["swap"]["gap_b"] == pytest.approx(-1e-6, rel=1e-3)
    text = parting.markdown(result, a, planted)
    assert f"| the order of the classes by score | {k} |" in text


def test_a_folder_without_a_trace_is_refused_with_the_remedy(two_walks, tmp_path):
    with pytest.raises(FileNotFoundError, match="--trace"):
        parting.first_differences(two_walks[0], str(tmp_path))


def _avx2_fma():
    try:
        flags = open("/proc/cpuinfo").read()
    except OSError:
        return False
    return " avx2 " in flags and " fma " in flags


BLAS_ARCH = ("import egoloc, numpy; from threadpoolctl import threadpool_info; "
             "print(sorted({i['architecture'] for i in threadpool_info() "
             "if i['user_api'] == 'blas'}))")


@pytest.mark.skipif(not _avx2_fma(), reason="needs an x86-64 CPU with AVX2 and FMA")
def test_egoloc_loaded_before_numpy_pins_openblas_kernel_unless_one_is_set():
    import subprocess
    import sys
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    run = lambda code, **extra: subprocess.run([sys.executable, "-c", code],
                                               env={**env, **extra}, capture_output=True,
                                               text=True, check=True).stdout.strip()
    assert run(BLAS_ARCH) == "['Haswell']"
    assert run(BLAS_ARCH, OPENBLAS_CORETYPE="Sandybridge") == "['Sandybridge']"
    # NumPy first: too late to pin, and nothing is set
    assert run("import numpy, os, egoloc; print(os.environ.get('OPENBLAS_CORETYPE'))") \
        == "None"
