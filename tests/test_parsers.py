"""ver_cli.parsers: a command's parser and what it makes of an argv, got without running the command."""
from __future__ import annotations

import argparse
import os

import pytest

from ver_cli import parsers
from ver_cli.parsers import PIPELINE, capture, parse, parser_of


def _main_with(build):
    """A main(argv) that builds its parser with `build(ap)`, parses and then does work (it must never get there)."""
    def main(argv=None):
        ap = argparse.ArgumentParser(prog="toy")
        build(ap)
        ap.parse_args(argv)
        raise AssertionError("main() ran past its parse")
    return main


def test_capture_returns_the_parser_and_namespace_and_stops_main_there():
    got = capture(_main_with(lambda ap: ap.add_argument("--n", type=int, default=1)), ["--n", "3"])
    assert got.ok and got.args.n == 3
    assert [a.dest for a in got.parser._actions] == ["help", "n"]


def test_a_refused_argv_gives_argparse_s_status_and_message():
    got = capture(_main_with(lambda ap: ap.add_argument("--n", type=int, required=True)), ["--n", "x"])
    assert not got.ok and got.status == 2
    assert "toy: error: argument --n: invalid int value: 'x'" in got.message
    assert got.message.startswith("usage: toy")


def test_unrecognised_arguments_are_refused_as_parse_args_refuses_them():
    got = capture(_main_with(lambda ap: None), ["--nope"])
    assert got.status == 2 and "unrecognized arguments: --nope" in got.message


def test_help_exits_0_with_the_help_as_message():
    got = capture(_main_with(lambda ap: ap.add_argument("--n", help="how many")), ["--help"])
    assert got.status == 0 and "how many" in got.message


def test_parse_known_args_and_subparsers_are_captured_at_the_outermost_parse():
    def main(argv=None):
        ap = argparse.ArgumentParser(prog="toy")
        sub = ap.add_subparsers(dest="cmd")
        sub.add_parser("go").add_argument("--far", action="store_true")
        ap.parse_known_args(argv)
        raise AssertionError("main() ran past its parse")

    got = capture(main, ["go", "--far", "--extra"])
    args, extra = got.args
    assert (args.cmd, args.far, extra) == ("go", True, ["--extra"])
    assert got.parser.prog == "toy"


def test_a_main_that_catches_exception_still_stops_at_its_parse():
    def main(argv=None):
        try:
            argparse.ArgumentParser(prog="toy").parse_args(argv)
        except Exception:
            pass
        raise AssertionError("main() ran past its parse")

    assert capture(main, []).ok


def test_a_main_that_never_parses_is_an_error():
    with pytest.raises(RuntimeError, match="returned without parsing"):
        capture(lambda argv=None: None, [])


def test_argparse_is_unpatched_afterwards():
    capture(_main_with(lambda ap: None), [])
    assert argparse.ArgumentParser().parse_args([]) == argparse.Namespace()


@pytest.mark.parametrize("name", [p[0] for p in PIPELINE])
def test_every_command_s_parser_is_got_without_writing_anything(name, tmp_path, monkeypatch):
    """Run in an empty folder, with the required flags given a folder inside it: nothing is made there (no main()
    of ver_cli does work before it parses)."""
    monkeypatch.chdir(tmp_path)
    p = parser_of(name)
    required = [a.option_strings[0] for a in p._actions if a.required and a.option_strings]
    argv = [x for flag in required for x in (flag, "made_by_main")]
    got = parse(name, argv)
    assert got.ok, got.message
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("path", parsers.scripts())
def test_every_diagnostic_and_benchmark_parser_is_got_without_writing_anything(path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    got = parse(path, ["--help"])
    assert got.status == 0 and got.message.startswith("usage:")
    assert os.listdir(tmp_path) == []


def test_the_pipeline_table_names_pyproject_s_console_commands():
    import tomllib

    entry = tomllib.loads((parsers.REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert {console: f"ver_cli.{name}:cli" for name, console, _ in PIPELINE} == entry


def test_the_options_table_shows_flags_values_defaults_and_help():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True, help="a <scan> folder | another")
    ap.add_argument("--agent", nargs="+", choices=["a", "b"], default=["a", "b"])
    ap.add_argument("--fast", action="store_true")
    ap.add_argument("--cone", metavar="DEG", type=float, default=0.5, help="half-angle (default %(default)s)")
    ap.add_argument("--hidden", help=argparse.SUPPRESS)
    ap.add_argument("overrides", nargs="*")
    assert parsers.options_table(ap, "toy").splitlines()[2:] == [
        "| `--out` | `OUT` | required | a &lt;scan> folder \\| another |",
        "| `--agent` | `{a,b} ...` | `a b` |  |",
        "| `--fast` |  | off |  |",
        "| `--cone` | `DEG` | `0.5` | half-angle (default 0.5) |",
        "| `overrides` (positional) | `[overrides ...]` |  |  |",
    ]


def test_write_replaces_the_page_in_one_step(tmp_path, monkeypatch):
    monkeypatch.setattr(parsers, "render", lambda: "page\n")
    target = tmp_path / "pipeline.md"
    target.write_text("old\n")
    parsers.main(["--write", str(target)])
    assert target.read_text() == "page\n"
    assert os.listdir(tmp_path) == ["pipeline.md"]


def test_the_page_is_the_same_each_time_and_names_no_path_of_this_machine():
    page = parsers.render()
    assert parsers.render() == page
    assert str(parsers.REPO) not in page and str(parsers.REPO.parent) not in page
    assert [line for line in page.splitlines() if line.startswith("### ")][:2] == [
        "### 1. Scenes: `ver-make-scenes` or `python scripts/make_scenes.py`",
        "### 2. Benchmark: `ver-make-benchmark` or `python scripts/make_benchmark.py`"]
