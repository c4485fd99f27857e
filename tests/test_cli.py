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
    assert sorted(p.relative_to(docs).as_posix() for p in docs.rglob("*.md")) == [
        "runs/policy_study/ws801/study.md", "runs/policy_study/ws806/study.md",
        "runs/table1/table1.md"]
    assert (docs / "runs/policy_study/ws806/study.md").read_text() == "s806"
    assert len(copied) == 3
    assert "nothing to publish" in publish.main(str(tmp_path / "empty"), str(docs))


# --- the help: `egoloc --help` lists every command once, in its group, with what it needs ---

GROUPS = ("run and look", "reproduce", "studies", "benchmarks", "data", "maintenance")


def _subcommands():
    import argparse
    from egoloc.cli import build_parser
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


def _help(argv, capsys):
    with pytest.raises(SystemExit) as done:
        main(argv + ["--help"])
    assert done.value.code == 0
    return capsys.readouterr().out


def test_help_says_what_egoloc_does_and_the_usual_order(capsys):
    text = _help([], capsys)
    about = text[:text.index("run and look:")]
    assert "particle filter" in about and "planner" in about and "Iwata" in about
    order = ["make test", "egoloc demo", "egoloc reproduce --quick", "egoloc reproduce ",
             "egoloc episode ws806 --mode active --viz ep.png", "egoloc study",
             "egoloc docs"]
    places = [about.index(step) for step in order]
    assert places == sorted(places)
    assert "exit status" in text[text.index("options:"):]     # the exit codes, at the end
    for word in ("issue", "review", "simulator 5", "c198c95"):
        assert word not in text


def test_every_command_is_in_exactly_one_group_in_order(capsys):
    text = _help([], capsys)
    listing = text[text.index("run and look:"):text.index("positional arguments:")]
    starts = [listing.index(f"\n{g}:") if i else 0 for i, g in enumerate(GROUPS)]
    assert starts == sorted(starts)                  # the groups in the stated order
    blocks = dict(zip(GROUPS, (listing[a:b] for a, b in zip(starts, starts[1:] + [None]))))
    expected = {"run and look": {"workspace", "render", "episode", "demo"},
                "reproduce": {"reproduce"},
                "studies": {"longterm", "parting", "walks", "study", "headroom",
                            "planner-choice", "kidnap", "sweep",
                            "coarseness", "peer", "learning-curve", "histogram-study",
                            "histogram-fit", "filter-ablation", "fusion",
                            "fusion-summary"},
                "benchmarks": {"bench", "soak", "speedup"},
                "data": {"dataset", "export", "train"},
                "maintenance": {"docs"}}
    commands = set(_subcommands())
    assert commands == set().union(*expected.values())
    for group, block in blocks.items():
        # the first word of each listed line is its command ("workspace show": workspace)
        listed = [line.split()[0] for line in block.splitlines()
                  if line.startswith("  ") and not line.startswith("   ")]
        assert sorted(listed) == sorted(expected[group]), group
    for name in commands:
        assert sum(f"\n  {name} " in block for block in blocks.values()) == 1, name


def test_every_command_help_says_what_it_needs(capsys):
    for name in _subcommands():
        assert "needs: " in _help([name], capsys), name
    assert "needs: nothing" in _help(["workspace", "show"], capsys)
    study = " ".join(_help(["study"], capsys).split())
    assert "none beats the best" in study and "needs: egoloc reproduce" in study
    assert "why the planner helps" not in study
    for name in ("episode", "study", "headroom", "peer"):
        assert "needs: egoloc reproduce" in _help([name], capsys), name
    assert "egoloc dataset WS" in " ".join(_help(["train"], capsys).split())


# --- the studies that were python -c one-liners: each command calls its function with the
# function's own defaults ---

def _defaults(func):
    import inspect
    return {k: p.default for k, p in inspect.signature(func).parameters.items()
            if p.default is not inspect.Parameter.empty}


def _record(monkeypatch, target, result=None):
    """Replace ``target`` (module, name) by a recorder; returns its list of (args, kwargs)."""
    calls = []
    module, name = target

    def fake(*args, **kwargs):
        calls.append((args, kwargs))
        return result
    monkeypatch.setattr(module, name, fake)
    return calls


def test_walks_makes_the_table_of_the_walks_given(monkeypatch, capsys):
    from egoloc.experiments import longterm
    out = _defaults(longterm.walks)["out"]
    calls = _record(monkeypatch, (longterm, "walks"), "| table |\n")
    assert main(["walks", "runs/longterm/ws801", "runs/longterm/ws801-walk1"]) == 0
    assert calls == [((["runs/longterm/ws801", "runs/longterm/ws801-walk1"], out), {})]
    assert "| table |" in capsys.readouterr().out


def test_coarseness_reports_the_coarseness_sweep(monkeypatch):
    from egoloc.experiments import coarseness
    sweep_dir = _defaults(coarseness.report)["sweep_dir"]
    calls = _record(monkeypatch, (coarseness, "report"), "text")
    assert main(["coarseness"]) == 0 and main(["coarseness", "runs/sweep/other"]) == 0
    assert calls == [((sweep_dir,), {}),
                     (("runs/sweep/other",), {})]


def test_coarseness_without_its_sweep_names_the_sweep_command(capsys, tmp_path):
    assert main(["coarseness", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "egoloc sweep docs/sweeps/coarseness.toml" in err and len(err.splitlines()) == 1


def test_walks_of_an_unfinished_walk_names_the_command(capsys, tmp_path):
    assert main(["walks", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"egoloc longterm WS [--walk N] --out {tmp_path}" in err
    assert len(err.splitlines()) == 1


def test_learning_curve_runs_the_default_curves(monkeypatch, tmp_path):
    from egoloc.experiments import learning_curve
    defaults = _defaults(learning_curve.run)
    calls = _record(monkeypatch, (learning_curve, "run"), [])
    monkeypatch.setattr(learning_curve, "curve_markdown", lambda rows, config: "")
    monkeypatch.chdir(tmp_path)
    assert main(["learning-curve", "--jobs", "1"]) == 0
    (config,), kw = calls[0]
    assert config == defaults["config"] == learning_curve.CurveConfig()
    assert kw["out"] == defaults["out"] and kw["data_root"] == defaults["data_root"]
    assert main(["learning-curve", "--workspaces", "ws801", "--jobs", "1"]) == 0
    assert calls[1][0][0].workspaces == ("ws801",)


def test_histogram_study_and_fit_call_the_study_with_its_defaults(monkeypatch, tmp_path,
                                                                   capsys):
    from egoloc.experiments import histogram_study as h
    study_defaults, defaults = _defaults(h.run), _defaults(h.fit_budget)
    study = _record(monkeypatch, (h, "run"))
    fit = _record(monkeypatch, (h, "fit_budget"))
    monkeypatch.chdir(tmp_path)
    assert main(["histogram-study", "ws806", "--jobs", "1"]) == 0
    (ws, out, config), kw = study[0]
    assert (ws, out, config) == ("ws806", "runs/histogram_study", h.StudyConfig())
    assert config == study_defaults["config"]
    assert kw["data_root"] == study_defaults["data_root"]
    assert "runs/histogram_study/ws806-study.md" in capsys.readouterr().out

    assert main(["histogram-fit", "ws806", "--c", "100", "--jobs", "1"]) == 0
    (ws, out, c, config), kw = fit[0]
    assert (ws, out, c, config) == ("ws806", "runs/histogram_fit", 100.0, defaults["config"])
    assert kw["lbfgs_iters"] == defaults["lbfgs_iters"]
    assert kw["saga_epochs"] == defaults["saga_epochs"]
    assert kw["data_root"] == defaults["data_root"]
    # the SGD's choice of docs/design/classifiers.md: no L-BFGS row, SAGA at 20 epochs
    assert main(["histogram-fit", "ws806", "--c", "100", "--train", "67200", "--lbfgs-iters",
                 "--saga-epochs", "20", "--out", "runs/x", "--jobs", "1"]) == 0
    (ws, out, c, config), kw = fit[1]
    assert out == "runs/x" and config == h.StudyConfig(n_train=67200)
    assert kw["lbfgs_iters"] == () and kw["saga_epochs"] == (20,)


def test_filter_ablation_calls_the_ablation_with_its_defaults(monkeypatch, capsys):
    from egoloc.bench import lab_rrpf
    defaults = _defaults(lab_rrpf.ablation)
    calls = _record(monkeypatch, (lab_rrpf, "ablation"), {"single view": 0.5, "default": 0.75})
    assert main(["filter-ablation"]) == 0
    (ws,), kw = calls[0]
    assert ws == defaults["ws_name"]
    assert kw == {"n_episodes": defaults["n_episodes"], "seed": defaults["seed"]}
    assert "  default      0.750" in capsys.readouterr().out
    assert main(["filter-ablation", "--episodes", "1000", "--seed", "1"]) == 0
    assert calls[1][1] == {"n_episodes": 1000, "seed": 1}


@pytest.mark.parametrize("argv", [["histogram-study", "nowhere"],
                                  ["histogram-fit", "nowhere", "--c", "1"],
                                  ["learning-curve", "--workspaces", "ws801,nowhere"]])
def test_new_studies_refuse_an_unknown_workspace_before_any_folder(argv, capsys, tmp_path,
                                                                   monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert "unknown workspace" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_kidnap_without_a_classifier_names_the_command_and_makes_no_folder(capsys, tmp_path,
                                                                          monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["kidnap", "ws801", "--runs", str(tmp_path / "none")]) == 2
    assert "egoloc train ws801 --classifier gcn" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_episode_quick_reads_the_quick_runs_folders(monkeypatch):
    from egoloc.experiments import table1
    seen = []
    monkeypatch.setattr(table1, "episode", lambda *a: seen.append(a) or "ok")
    assert main(["episode", "ws806", "--quick"]) == 0
    assert main(["episode", "ws806"]) == 0
    assert main(["episode", "ws806", "--quick", "--table1", "elsewhere"]) == 0
    assert [(a[4], a[5]) for a in seen] == [("runs/train-quick", "runs/table1-quick"),
                                            ("runs/train", "runs/table1"),
                                            ("runs/train-quick", "elsewhere")]


@pytest.mark.parametrize("code, exits_now", [(0, False), (2, False), (1, True), (130, True)])
def test_the_program_ends_at_once_after_an_interrupt_or_a_dead_worker(monkeypatch, code,
                                                                      exits_now):
    # after Ctrl-C or a dead worker, a pool thread blocked on a half-sent result must not
    # keep the process alive: run() ends it with os._exit once the line is printed
    import egoloc.cli as cli
    ended = []
    monkeypatch.setattr(cli, "main", lambda argv=None: code)
    monkeypatch.setattr(cli.os, "_exit", lambda c: ended.append(("os._exit", c)))
    monkeypatch.setattr(cli.sys, "exit", lambda c: ended.append(("sys.exit", c)))
    cli.run([])
    assert ended[0] == ("os._exit" if exits_now else "sys.exit", code)
