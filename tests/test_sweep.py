"""egoloc sweep: a grid of one-cell Table 1 runs, one row each, resumed after an interruption,
and bad configs refused in one line."""
import csv
import json

import pytest

from egoloc.cli import main
from egoloc.experiments import sweep
from egoloc.jobs import Runner

SPEC = """
name = "tiny"
[grid]
mode = ["single", "passive"]
n_particles = [300, 600]
[fixed]
workspace = "ws806"
classifier = "histogram"
n_train_views = 600
n_test_views = 50
n_test_episodes = 12
n_train_episodes = 10
"""


def test_a_sweep_writes_one_row_per_run_and_resumes(tmp_path, capsys, monkeypatch):
    path = tmp_path / "tiny.toml"
    path.write_text(SPEC)
    out = tmp_path / "sweeps"
    calls = []
    from egoloc.experiments import table1
    original = table1._write_run

    def interrupted_after_two(*args):
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(args)
        return original(*args)
    monkeypatch.setattr(table1, "_write_run", interrupted_after_two)
    assert main(["sweep", str(path), "--out", str(out), "--jobs", "1"]) == 130
    rows = list(csv.DictReader(open(out / "tiny" / "results.csv")))
    assert len(rows) == 2                       # the two finished runs survive the Ctrl-C
    monkeypatch.setattr(table1, "_write_run", original)
    capsys.readouterr()                         # resumed on two worker processes
    assert main(["sweep", str(path), "--out", str(out), "--jobs", "2"]) == 0
    assert "4 of 4 runs finished (2 now)" in capsys.readouterr().out
    rows = list(csv.DictReader(open(out / "tiny" / "results.csv")))
    assert [(r["mode"], r["n_particles"]) for r in rows] == [
        ("single", "300"), ("single", "600"), ("passive", "300"), ("passive", "600")]
    merged = json.loads((out / "tiny" / "metrics.json").read_text())
    for r in rows:
        assert float(r["top1"]) == pytest.approx(merged[r["run"]]["top1"]["top1"], abs=1e-4)
        assert int(r["n"]) == 12
    # every run records the seconds of the one classifier they share, reused or not
    timing = list(csv.DictReader(open(out / "tiny" / "timing.csv")))
    assert len({r["classifier_train_s"] for r in timing}) == 1
    assert float(timing[0]["classifier_train_s"]) > 0
    # runs that differ only in mode and particles share one dataset and one classifier
    assert len(list((out / "tiny" / "train").iterdir())) == 1
    assert len(list((out / "tiny" / "data" / "ws806").iterdir())) == 1
    # a run pooled with the others gives what it gives alone (own dataset and classifier)
    run = next(r for r in sweep.runs(sweep.load_spec(path))
               if sweep.run_id(r) == rows[2]["run"])
    alone = tmp_path / "alone"
    table1.run(sweep.config_of(run), out=str(alone / "t1"), data_root=str(alone / "data"),
               runs_root=str(alone / "train"), runner=Runner(1))
    pooled = out / "tiny" / "runs" / rows[2]["run"]
    assert (alone / "t1" / "episodes.csv").read_bytes() == (pooled / "episodes.csv").read_bytes()
    assert (alone / "t1" / "metrics.json").read_bytes() == (pooled / "metrics.json").read_bytes()
    # a run of another version, or one whose last files are missing, is run again
    first, second = (out / "tiny" / "runs" / rows[0]["run"], out / "tiny" / "runs" / rows[1]["run"])
    metrics = json.loads((first / "metrics.json").read_text())
    metrics["version"]["sim_version"] -= 1
    (first / "metrics.json").write_text(json.dumps(metrics))
    (second / "table1.md").unlink()
    capsys.readouterr()
    assert main(["sweep", str(path), "--out", str(out), "--jobs", "1"]) == 0
    assert "4 of 4 runs finished (2 now)" in capsys.readouterr().out


@pytest.mark.parametrize("text, says", [
    ('name = "x"\n[grid]\nparticles = [1]\n', "unknown setting(s) particles"),
    ('name = "x"\n[grid]\nmode = []\n', "must be a non-empty list"),
    ('name = "x"\n[grid]\nseed = [0, 0]\n', "grid seed repeats a value"),
    ('name = "x"\n[grid]\nmode = ["sideways"]\n', "mode 'sideways' is not one of"),
    ('name = "x"\n[fixed]\nworkspace = "ws999"\n', "unknown workspace 'ws999'"),
    ('name = "x"\n[grid\n', "is not valid TOML"),
    ('[grid]\nmode = ["single"]\n', "\"name\" must be a folder name"),
    ('name = "x"\n[grids]\nmode = ["single"]\n', "unknown key(s) grids"),
    ('name = "x"\n[grid]\ncell_m = [2.0, 0.0]\n', "cell_m must be a number > 0"),
    ('name = "x"\n[fixed]\nnoise_level = "1"\n', "noise_level must be a number in 0..4"),
    ('name = "x"\n[fixed]\nn_particles = 1.5\n', "n_particles must be an integer >= 1"),
    ('name = "x"\n[fixed]\nseed = -1\n', "seed must be an integer >= 0")])
def test_a_bad_sweep_config_is_one_line(tmp_path, capsys, text, says):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["sweep", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert not (tmp_path / "o").exists()
