"""Provenance of every figure the README and the docs' results pages quote, and the docs' index.

A figure counts as sourced only when it is in a file that a command wrote: the files under
docs/runs/ that the manifest (``egoloc.experiments.publish.PUBLISHED``, what ``make docs``
copies) names. Prose pages never count as sources, so a number moved from the README into a
prose page is still checked. Settings (the paper's parameters, the experiments' defaults) are
taken from the experiment configs in the code, never typed here.
"""
import dataclasses
import fnmatch
import pathlib
import re

from egoloc.experiments import publish

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
# The pages whose figures are checked: the README and every results page of docs/.
RESULTS_PAGES = ("README.md", "docs/table1.md", "docs/planners.md", "docs/policy-study.md",
                 "docs/histogram.md", "docs/long-walks.md", "docs/kidnapping.md",
                 "docs/speed.md", "docs/coarseness.md", "docs/filters.md", "docs/soak.md",
                 "docs/README.md")
# Numbers in prose that are neither results nor settings of a config.
NOT_RESULTS = {"2025": "the paper's year", "130": "the exit status after Ctrl-C",
               "270": "the node feature length, 10 labels x 3 sizes x 9 locations"}
NUMBER = r"(?<![\w.\-/])\d[\d,]*(?:\.\d+)?"


def manifest_files():
    """The files under docs/runs/ that the manifest names."""
    runs = DOCS / publish.DOCS_RUNS
    return sorted(p for p in runs.rglob("*") if p.is_file()
                  and any(fnmatch.fnmatch(p.relative_to(runs).as_posix(), pattern)
                          for pattern in publish.PUBLISHED))


def page_numbers(text):
    """The figures of a prose page: code blocks, code spans, link targets, preset names and
    headings' anchors left out (commands, paths and names, not results)."""
    text = re.sub(r"```.*?```", " ", text, flags=re.S)
    text = re.sub(r"`[^`]*`", " ", text)
    text = re.sub(r"\]\([^)]*\)", "]", text)
    text = re.sub(r"\bws8\d\d\b|\b008\d\d\b", " ", text)
    text = re.sub(r"\bp [<>] [\d.e-]+", " ", text)        # significance levels, not results
    return {n.rstrip(".,").replace(",", "") for n in re.findall(NUMBER, text)}


def _numbers_of(value):
    if isinstance(value, bool) or value is None:
        return set()
    if isinstance(value, (int, float)):
        return {f"{value:g}", str(value), f"{value:,}".replace(",", "")}
    if isinstance(value, (tuple, list)):
        return set().union(*map(_numbers_of, value)) if value else set()
    return set()


def settings():
    """Every numeric default of the experiments' configs (the paper's parameters among them)."""
    from egoloc.dataset import DatasetConfig
    from egoloc.experiments.headroom import HeadroomConfig
    from egoloc.experiments.kidnap import KidnapConfig
    from egoloc.experiments.longterm import LongtermConfig
    from egoloc.experiments.fusion import FusionConfig
    from egoloc.experiments.planner_choice import ChoiceConfig
    from egoloc.experiments.policy_study import StudyConfig
    from egoloc.experiments.soak import SoakConfig
    from egoloc.experiments.table1 import Table1Config
    from egoloc.experiments.train import TrainConfig
    found = set()
    for cls in (Table1Config, DatasetConfig, TrainConfig, HeadroomConfig, KidnapConfig,
                LongtermConfig, StudyConfig, SoakConfig, FusionConfig, ChoiceConfig):
        for field in dataclasses.fields(cls):
            default = field.default if field.default is not dataclasses.MISSING else (
                field.default_factory() if field.default_factory is not dataclasses.MISSING
                else None)
            found |= _numbers_of(default)
    return found


def known_numbers(files=None):
    """The numbers of the manifest's text files, and the configs' settings."""
    found = settings() | set(NOT_RESULTS)
    for path in files if files is not None else manifest_files():
        if path.suffix in (".md", ".csv", ".json"):
            found.update(n.replace(",", "") for n in re.findall(r"\d[\d,]*(?:\.\d+)?",
                                                                 path.read_text()))
    return found


def unsourced(page_text, known):
    return sorted(n for n in page_numbers(page_text) if n not in known)


def test_every_results_figure_is_in_a_command_written_file():
    known = known_numbers()
    missing = {page: unsourced((ROOT / page).read_text(), known) for page in RESULTS_PAGES}
    assert {p: m for p, m in missing.items() if m} == {}


def test_every_file_under_docs_runs_is_in_the_manifest():
    runs = DOCS / publish.DOCS_RUNS
    on_disk = sorted(p for p in runs.rglob("*") if p.is_file())
    assert on_disk == manifest_files() and len(on_disk) > 20


def test_a_planted_prose_only_figure_is_caught():
    known = known_numbers()
    readme = (ROOT / "README.md").read_text()
    planted = readme + "\nTop-1 reached 97.3142 %.\n"
    assert unsourced(planted, known) == ["97.3142"]
    # a prose page is no source: the manifest names none, so a figure typed into one is
    # still unknown when the README quotes it
    assert {ROOT / page for page in RESULTS_PAGES}.isdisjoint(manifest_files())
    # and a figure that a command-written file holds passes
    table1 = (DOCS / "runs" / "table1" / "table1.md").read_text()
    figure = re.search(r"\*\*(\d+\.\d)\*\*", table1).group(1)
    assert unsourced(f"Top-1 reached {figure} %.", known) == []


def test_the_docs_index_links_every_file_and_every_link_resolves():
    index = (DOCS / "README.md").read_text()
    linked = {(DOCS / target.split("#")[0]).resolve()
              for target in re.findall(r"\]\(([^)\s]+)\)", index) if "://" not in target}
    files = {p.resolve() for p in DOCS.rglob("*") if p.is_file()} - {(DOCS / "README.md").resolve()}
    assert sorted(str(p.relative_to(DOCS)) for p in files - linked) == []
    broken = []
    for page in [ROOT / "README.md", *DOCS.rglob("*.md")]:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            path = target.split("#")[0]
            if "://" in target or not path:
                continue
            if not (page.parent / path).exists():
                broken.append(f"{page.relative_to(ROOT)}: {target}")
    assert broken == []


def test_the_readme_is_a_front_door():
    lines = (ROOT / "README.md").read_text().split("\n")
    head = "\n".join(lines[:40])
    assert len(lines) <= 250
    assert "make test" in head and "make reproduce" in head and "docs/README.md" in head
