"""The pages hold what the repository holds: docs/pipeline.md is the parsers' page as generated now; links, paths
in backticks and the commands of shell code blocks name what exists and what the parsers take; the README and
the pages keep to their budgets and name no internal label. The checks are tests/doc_checks.py, each tested on
small texts in tests/test_doc_checks.py.

Pages: README.md and docs/*.md, docs/results/*.md; the links also of docs/notebook/ (the experiment archive,
which names old working folders and so is spared the other checks)."""
from __future__ import annotations

from pathlib import Path

import pytest

from tests import doc_checks as dc
from ver_cli import parsers

REPO = Path(__file__).resolve().parents[1]
PIPELINE_PAGE = REPO / "docs" / "pipeline.md"
CONSOLE = {console: name for name, console, _ in parsers.PIPELINE}


def _rel(paths) -> list[str]:
    return sorted(p.relative_to(REPO).as_posix() for p in paths)


PAGES = _rel([REPO / "README.md", *(REPO / "docs").glob("*.md"), *(REPO / "docs" / "results").glob("*.md")])
ALL_PAGES = _rel([REPO / "README.md", *(REPO / "docs").rglob("*.md")])
PROSE_PAGES = [p for p in PAGES if p != "docs/pipeline.md"]


def _report(problems: list[dc.Problem]) -> str:
    return f"{len(problems)} problem(s):\n" + "\n".join(map(str, problems))


def test_pipeline_md_is_what_the_generator_writes_now():
    want = parsers.render()
    have = PIPELINE_PAGE.read_text() if PIPELINE_PAGE.exists() else ""
    if have != want:
        first = next((i for i, (a, b) in enumerate(zip(have.splitlines(), want.splitlines()), 1) if a != b),
                     min(len(have.splitlines()), len(want.splitlines())) + 1)
        pytest.fail(f"docs/pipeline.md:{first}: differs from the commands' parsers: run "
                    "python -m ver_cli.parsers --write docs/pipeline.md")


@pytest.mark.parametrize("page", ALL_PAGES)
def test_every_relative_link_names_an_existing_file_and_section(page):
    problems = dc.check_links(REPO / page, REPO)
    assert not problems, _report(problems)


@pytest.mark.parametrize("page", PAGES)
def test_every_repository_path_in_backticks_exists(page):
    problems = dc.check_paths(REPO / page, REPO)
    assert not problems, _report(problems)


@pytest.mark.parametrize("page", PAGES)
def test_every_command_in_a_shell_block_parses(page, tmp_path, monkeypatch):
    """`python scripts/NAME.py ...`, `python -m ver_cli.NAME ...`, `ver-NAME ...` (also after VAR=x and under
    torchrun) and `python diagnostics/X.py ...`, `python benchmarks/bench_X.py ...`: each parser takes the
    command's arguments. [--flag] counts as given, a|b as a; a $VAR or <name> is the value 1; a command with
    '...' is skipped. Run in an empty folder (the parse does no work; see tests/test_parsers.py)."""
    monkeypatch.chdir(tmp_path)
    problems = dc.check_commands(REPO / page, REPO, CONSOLE, parsers.parse)
    assert not problems, _report(problems)


def test_readme_keeps_to_its_budget():
    problems = dc.check_budget(REPO / "README.md", REPO, max_lines=250, max_words=2500)
    assert not problems, _report(problems)


@pytest.mark.parametrize("page", PROSE_PAGES)
def test_no_sentence_or_paragraph_is_too_long(page):
    """Outside code, tables and headings: at most 60 words a sentence, 150 a paragraph (a list item is one)."""
    problems = dc.check_prose(REPO / page, REPO, max_sentence=60, max_paragraph=150)
    assert not problems, _report(problems)


@pytest.mark.parametrize("page", PAGES)
def test_no_page_names_an_internal_label(page):
    problems = dc.check_labels(REPO / page, REPO)
    assert not problems, _report(problems)
