"""Every number in the README's results sections comes from a committed file under docs/
(written by a listed command and copied there by ``make docs``), never typed in by hand."""
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]
# Settings quoted in the results sections, not results: allowed without a docs/ source.
CONSTANTS = {"250"}   # TEST_BLOCK, test episodes per job
RESULTS = ("\n## Results", "\n## How it works")     # from the first heading to the second
NUMBER = r"(?<![\w.\-/])\d[\d,]*(?:\.\d+)?"


def readme_numbers(text):
    """The numbers of the results sections, code spans, code blocks and link targets left
    out (commands and paths, not results)."""
    start, end = (text.index(h) for h in RESULTS)
    section = re.sub(r"```.*?```", " ", text[start:end], flags=re.S)
    section = re.sub(r"`[^`]*`", " ", section)
    section = re.sub(r"\]\([^)]*\)", "]", section)
    section = re.sub(r"\bws8\d\d\b|§\d+(\.\d+)*|\bsimulator \d+\b", " ", section)
    return [n.rstrip(".,") for n in re.findall(NUMBER, section)]


def docs_numbers():
    found = set()
    for path in (ROOT / "docs").rglob("*"):
        if path.suffix in (".md", ".csv", ".json", ".toml"):
            found.update(n.replace(",", "") for n in re.findall(r"\d[\d,]*(?:\.\d+)?",
                                                                 path.read_text()))
    return found


def test_every_readme_result_is_in_a_docs_file():
    known = docs_numbers()
    text = (ROOT / "README.md").read_text()
    missing = sorted({n for n in readme_numbers(text)
                      if n not in CONSTANTS and n.replace(",", "") not in known})
    assert missing == [], f"README figures found in no docs/ file: {missing}"


def test_a_figure_edited_by_hand_is_caught():
    text = (ROOT / "README.md").read_text()
    start = text.index(RESULTS[0])
    planted = text[:start] + RESULTS[0] + "\n\nTop-1 reached 97.3142 %.\n" + text[start + len(
        RESULTS[0]):]
    assert "97.3142" in readme_numbers(planted) and "97.3142" not in docs_numbers()
