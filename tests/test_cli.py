import pytest

from egoloc.cli import main


@pytest.mark.parametrize("argv, message", [
    (["render", "ws999", "--pose", "1", "1", "0"], "presets are ws800"),
    (["render", "ws801", "--pose", "0", "0", "0"], "not in free space"),
    (["render", "ws801", "--pose", "5", "3", "90", "--noise", "-1"], "level in 0..4"),
    (["train", "ws801", "--epochs", "0"], "must be an integer in 1..1,000"),
    (["longterm", "nowhere"], "unknown workspace"),
    (["kidnap", "nowhere"], "unknown workspace"),
])
def test_bad_input_is_one_line_and_exit_2(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)               # default output folders land here, if anywhere
    assert main(argv + (["--runs", str(tmp_path)] if argv[0] == "train" else [])) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []     # refused before any folder was made


def test_negative_seed_is_refused_by_the_parser(capsys):
    assert main(["dataset", "ws801", "--seed", "-1"]) == 2
    err = capsys.readouterr().err
    assert "in 0..4,294,967,295" in err and len(err.strip().splitlines()) == 1


def test_missing_trained_models_say_which_command_makes_them(capsys, tmp_path):
    assert main(["episode", "ws801", "--runs", str(tmp_path)]) == 2
    assert "egoloc train ws801 --classifier gcn" in capsys.readouterr().err


def test_render_writes_a_picture(tmp_path):
    out = tmp_path / "v.png"
    assert main(["render", "ws801", "--pose", "5", "3", "90", "--noise", "1", "-o", str(out)]) == 0
    assert out.stat().st_size > 10_000


def test_study_without_table1_planners_says_what_to_run(capsys, tmp_path):
    assert main(["study", "ws806", "--table1", str(tmp_path)]) == 2
    assert "make reproduce" in capsys.readouterr().err


def test_docs_copies_the_readme_ready_results_into_docs(tmp_path):
    from egoloc.experiments import publish
    runs, docs = tmp_path / "runs", tmp_path / "docs"
    for rel, text in (("table1/table1.md", "t1"), ("policy_study/ws806/study.md", "s806"),
                      ("policy_study/ws801/study.md", "s801"), ("table1/other.md", "x")):
        (runs / rel).parent.mkdir(parents=True, exist_ok=True)
        (runs / rel).write_text(text)
    copied = publish.publish(str(runs), str(docs))
    assert sorted(p.name for p in docs.iterdir()) == [
        "policy_study_ws801.md", "policy_study_ws806.md", "table1.md"]
    assert (docs / "policy_study_ws806.md").read_text() == "s806" and len(copied) == 3
    assert "nothing to publish" in publish.main(str(tmp_path / "empty"), str(docs))
