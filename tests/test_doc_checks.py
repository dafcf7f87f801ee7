"""The checks of tests/test_docs.py on small pages with known faults and known clean text: each finds what it
should and nothing else."""
from __future__ import annotations

from pathlib import Path

import pytest

from tests import doc_checks as dc
from ver_cli import parsers

CONSOLE = {console: name for name, console, _ in parsers.PIPELINE}


@pytest.fixture
def repo(tmp_path) -> Path:
    """A repository of three files: README.md, docs/guide.md (two sections) and scripts/make_scenes.py."""
    (tmp_path / "docs").mkdir()
    (tmp_path / "scripts").mkdir()
    (tmp_path / "scripts" / "make_scenes.py").write_text("")
    section = "## Set-up: `make setup` (once)\n\n"
    (tmp_path / "docs" / "guide.md").write_text("# Guide\n\n" + section * 2)
    (tmp_path / "README.md").write_text("")
    return tmp_path


def _page(repo: Path, text: str, name: str = "docs/page.md") -> Path:
    p = repo / name
    p.write_text(text)
    return p


def _messages(problems) -> list[str]:
    return [f"{p.line}: {p.message}" for p in problems]


# ---- reading markdown ------------------------------------------------------------------------------------------

def test_lines_know_the_code_block_each_lies_in():
    text = "a\n```bash\nx\n~~~\n```\nb\n~~~\n```py\n~~~\n"
    assert [(ln.number, ln.fence) for ln in dc.lines(text)] == [
        (1, None), (2, "bash"), (3, "bash"), (4, "bash"), (5, "bash"), (6, None), (7, ""), (8, ""), (9, "")]


def test_code_spans_and_double_backticks():
    assert dc.code_spans("run `a b` and ``c `d` e``, not this") == ["a b", "c `d` e"]


# ---- links -----------------------------------------------------------------------------------------------------

def test_links_finds_links_images_references_and_html_but_not_code():
    text = ("[a](x.md) ![b](img/p.png \"title\") [c [d]](y.md#s)\n"
            "`[no](code.md)`\n```\n[no](block.md)\n```\n[ref]: z.md\n<img src=\"q.png\"> <a href='r.md'>r</a>\n")
    assert dc.links(text) == [(1, "x.md"), (1, "img/p.png"), (1, "y.md#s"), (6, "z.md"), (7, "q.png"), (7, "r.md")]


@pytest.mark.parametrize("heading, slug", [
    ("Part 1: the pipeline", "part-1-the-pipeline"),
    ("3. Render: `ver-render` or `python scripts/render_dataset.py`",
     "3-render-ver-render-or-python-scriptsrender_datasetpy"),
    ("What the VER is (and isn't) — §3.4", "what-the-ver-is-and-isnt--34"),
    ("**Bold** and [a link](x.md) and _emphasis_ of snake_case", "bold-and-a-link-and-emphasis-of-snake_case"),
])
def test_slug_follows_github(heading, slug):
    assert dc.slug(heading) == slug


def test_a_repeated_heading_gets_a_numbered_anchor():
    assert dc.anchors("# A\n## A\n<a name=\"here\"></a>\n```\n# not a heading\n```\n") == {"a", "a-1", "here"}


def test_links_to_files_and_sections_that_exist_pass(repo):
    page = _page(repo, "[r](../README.md) [g](guide.md#set-up-make-setup-once-1) [s](../scripts/) [me](#top)\n"
                       "# Top\n[w](https://example.org/x.md) [m](mailto:a@b.c) [root](/docs/guide.md#guide)\n")
    assert dc.check_links(page, repo) == []


def test_a_link_to_a_missing_file_or_section_fails_with_its_line(repo):
    page = _page(repo, "intro\n[x](missing.md) [g](guide.md#no-such) [me](#nowhere)\n")
    assert _messages(dc.check_links(page, repo)) == [
        "2: the link (missing.md) names missing.md, which does not exist: fix the path (relative to this page) or "
        "remove the link",
        "2: the link (guide.md#no-such) names the section #no-such, which docs/guide.md has no heading for: use the "
        "slug of one of its headings (lowercase, spaces to '-', punctuation dropped)",
        "2: the link (#nowhere) names the section #nowhere, which docs/page.md has no heading for: use the slug of "
        "one of its headings (lowercase, spaces to '-', punctuation dropped)"]


def test_anchor_checks_can_be_limited_to_some_pages(repo):
    page = _page(repo, "[g](guide.md#no-such)\n")
    assert dc.check_links(page, repo, check_anchor=lambda target: target.name != "guide.md") == []


# ---- repository paths in backticks -----------------------------------------------------------------------------

@pytest.mark.parametrize("token, path", [
    ("scripts/x.py", "scripts/x.py"),
    ("ver_sim/geometry.py:42", "ver_sim/geometry.py"),
    ("(docs/design.md),", "docs/design.md"),
    ("benchmarks/bench_*.py", "benchmarks/bench_*.py"),
    ("Makefile", "Makefile"),
    ("pyproject.toml.", "pyproject.toml"),
    ("out/bench", None),
    ("ver_sim.geometry", None),
    ("scripts/<name>.py", None),
    ("docs/img/{a,b}.png", None),
    ("$ROOT/tests/x.py", None),
])
def test_repo_path_takes_repository_paths_only(token, path):
    assert dc.repo_path(token) == path


def test_paths_in_backticks_that_exist_pass(repo):
    page = _page(repo, "`python scripts/make_scenes.py --out out/x` `scripts/*.py` `docs/` `README.md:3`\n"
                       "```bash\npython scripts/gone.py\n```\n")
    assert dc.check_paths(page, repo) == []


def test_a_path_in_backticks_that_does_not_exist_fails(repo):
    page = _page(repo, "ok\nsee `python scripts/gone.py --a 1` and `tests/test_*.py`\n")
    assert _messages(dc.check_paths(page, repo)) == [
        "2: `python scripts/gone.py --a 1` names scripts/gone.py, which does not exist: fix the path, or write a "
        "placeholder as <name>",
        "2: `tests/test_*.py` names tests/test_*.py, which does not exist: fix the path, or write a placeholder as "
        "<name>"]


# ---- command lines in code blocks ------------------------------------------------------------------------------

def test_commands_are_found_after_prefixes_and_continuations():
    text = ("```bash\n"
            "# a comment; python scripts/make_scenes.py --houses 0\n"
            "OMP_NUM_THREADS=1 .venv/bin/python scripts/make_scenes.py --out $OUT \\\n"
            "    --houses 2   # two\n"
            "torchrun --nproc_per_node 2 --standalone scripts/train_perception.py --data d --out o\n"
            "ver-make-benchmark --out b && python -m ver_cli.fuse --data d --scan <scan> --out f.ply 2>&1 | tee log\n"
            "python diagnostics/nav_errors.py --data d out/eval/ver > log.txt\n"
            "python -c 'print(1)'; make test\n"
            "```\n"
            "```python\npython scripts/make_scenes.py\n```\n")
    assert [(c.line, c.target, c.argv) for c in dc.commands_in(text, CONSOLE)] == [
        (3, "make_scenes", ("--out", "1", "--houses", "2")),
        (5, "train_perception", ("--data", "d", "--out", "o")),
        (6, "make_benchmark", ("--out", "b")),
        (6, "fuse", ("--data", "d", "--scan", "1", "--out", "f.ply")),
        (7, "diagnostics/nav_errors.py", ("--data", "d", "out/eval/ver")),
    ]


def test_prompts_are_dropped_and_an_unclosed_quote_is_skipped_by_name():
    text = "```console\n$ ver-make-scenes --out x\nwrote 5 houses\n$ ver-make-scenes --out 'x\n```\n"
    assert [(c.target, c.argv, c.skipped) for c in dc.commands_in(text, CONSOLE)] == [
        ("make_scenes", ("--out", "x"), ""), ("?", (), "shlex cannot split it: No closing quotation")]


def test_optional_groups_and_alternatives_are_opened_and_ellipses_skipped():
    text = ("```\n"
            "python scripts/train_nav.py --data d --out o [--no-volume-state] [--neighbourhood 9] --device cpu|cuda\n"
            "python scripts/train_perception.py --data d --out o [model.x=1 ...]\n"
            "torchrun --nproc_per_node 2 scripts/train_nav.py ...\n"
            "```\n")
    assert [(c.argv, c.skipped) for c in dc.commands_in(text, CONSOLE)] == [
        (("--data", "d", "--out", "o", "--no-volume-state", "--neighbourhood", "9", "--device", "cpu"), ""),
        (("--data", "d", "--out", "o"), ""),
        ((), "a '...' stands for arguments left out"),
    ]


def test_commands_the_parsers_take_pass(repo):
    page = _page(repo, "```bash\npython scripts/make_scenes.py --out x --houses 3\nver-make-scenes --out y\n"
                       "python scripts/make_scenes.py ...\n```\n")
    (repo / "ver_cli").mkdir()
    (repo / "ver_cli" / "make_scenes.py").write_text("")
    assert dc.check_commands(page, repo, CONSOLE, parsers.parse) == []


def test_a_command_its_parser_refuses_fails_with_argparse_s_reason(repo):
    page = _page(repo, "```bash\npython scripts/make_scenes.py --out x --houses 0\n"
                       "python scripts/make_scenes.py --out x --colour red\n```\n")
    (repo / "ver_cli").mkdir()
    (repo / "ver_cli" / "make_scenes.py").write_text("")
    messages = _messages(dc.check_commands(page, repo, CONSOLE, parsers.parse))
    assert len(messages) == 2
    assert messages[0].startswith("2: `python scripts/make_scenes.py --out x --houses 0` is refused by its parser (")
    assert "argument --houses:" in messages[0] and messages[0].endswith("fix the command to the options of "
                                                                         "docs/pipeline.md")
    assert "unrecognized arguments: --colour red" in messages[1]


def test_a_command_of_no_script_fails(repo):
    page = _page(repo, "```bash\npython scripts/gone.py --a\npython diagnostics/gone.py\nver-gone\n```\n")
    assert _messages(dc.check_commands(page, repo, CONSOLE, parsers.parse)) == [
        "2: `python scripts/gone.py --a` runs gone, which is no command or script of the repository: fix the name",
        "3: `python diagnostics/gone.py` runs diagnostics/gone.py, which is no command or script of the repository: "
        "fix the name",
        "4: `ver-gone` runs ver-gone, which is no command or script of the repository: fix the name"]


def test_a_page_whose_every_command_is_skipped_fails(repo):
    page = _page(repo, "```bash\npython scripts/make_scenes.py ...\n```\n")
    assert _messages(dc.check_commands(page, repo, CONSOLE, parsers.parse)) == [
        "2: none of the 1 commands is parsed (each is skipped: a '...' stands for arguments left out): write at "
        "least one in full"]


def test_a_page_without_commands_passes(repo):
    assert dc.check_commands(_page(repo, "```bash\nmake demo\n```\n"), repo, CONSOLE, parsers.parse) == []


# ---- budgets and labels ----------------------------------------------------------------------------------------

def test_the_budget_counts_lines_and_words(repo):
    page = _page(repo, "one two\nthree\n")
    assert dc.check_budget(page, repo, max_lines=2, max_words=3) == []
    assert _messages(dc.check_budget(page, repo, max_lines=1, max_words=2)) == [
        "2: 2 lines (at most 1): move detail to docs/", "1: 3 words (at most 2): move detail to docs/"]


def test_paragraphs_skip_code_tables_headings_and_comments_and_split_list_items():
    text = ("# Title\n\nOne line\nand its next.\n\n- item one\n  goes on\n- item two\n\n| a | b |\n|---|---|\n\n"
            "```\nnot prose at all\n```\n<!-- a\ncomment -->\n> quoted\n")
    assert dc.paragraphs(text) == [(3, "One line and its next."), (6, "- item one goes on"), (8, "- item two"),
                                   (18, "quoted")]


def test_sentences_split_at_ends_but_not_at_abbreviations_or_decimals():
    text = ("It scores 0.5 m. The paper, e.g. Eq. (5) and Fig. 3, and Chen et al. Model it. Is it? Yes! "
            "`make demo` runs. i.e. nothing")
    assert dc.sentences(text) == ["It scores 0.5 m.", "The paper, e.g. Eq. (5) and Fig. 3, and Chen et al. Model it.",
                                  "Is it?", "Yes!", "`make demo` runs. i.e. nothing"]


def test_short_prose_passes_and_long_sentences_and_paragraphs_fail(repo):
    long_sentence = " ".join(["word"] * 61) + "."
    ok = " ".join(["word"] * 59) + ". " + " ".join(["Word"] * 59) + "."
    page = _page(repo, f"{ok}\n\n{long_sentence}\n\n{ok} Also {ok}\n\n```\n{long_sentence}\n```\n| {long_sentence} |\n")
    assert _messages(dc.check_prose(page, repo)) == [
        '3: a sentence of 61 words (at most 60), "word word word word word word word word ...": split it',
        '5: a paragraph of 237 words (at most 150), "word word word word word word word word ...": split it, or make '
        'it a list']


def test_a_link_counts_as_its_text(repo):
    page = _page(repo, "[" + " ".join(["w"] * 60) + "](" + "a/" * 50 + "x.md)\n")
    assert dc.check_prose(page, repo) == []


@pytest.mark.parametrize("text, label", [
    ("as issue 11 showed", "issue 11"), ("see Issues #3", "Issues #3"), ("Rule 19 says", "Rule 19"),
    ("on hold4", "hold4"), ("the F60 run", "F60"), ("F422", "F422"), ("C422 and", "C422"), ("(C60)", "C60"),
    ("H2:", "H2"), ("H3 holds", "H3"), ("LC720", "LC720"), ("RUNS=out/runs60L bash", "out/runs60L"),
    ("in this Session", "Session"), ("two sessions", "sessions"), ("no gpu was lent", "no gpu was lent"),
])
def test_each_internal_label_is_found(repo, text, label):
    assert _messages(dc.check_labels(_page(repo, f"fine\n{text}\n"), repo)) == [
        f"2: '{label}' is an internal label: say what it stands for (the result, the run, the reason) instead"]


def test_text_like_a_label_is_not_one(repo):
    page = _page(repo, "an H200 or h2 GPU, an obsession, out/run, 60 rules, the issue of 2 cores, F6, CH2\n")
    assert dc.check_labels(page, repo) == []
