"""Every command's argparse parser, got without running the command, and docs/pipeline.md written from them.

`capture(main, argv)` calls `main(argv)` with argparse's parse methods patched: the first parse records the parser
and what it made of `argv` (the namespace, or argparse's error message and exit status), then leaves main() by a
private exception, before any work. The commands are unchanged; a main() that does work before it parses (none of
ver_cli's does) would still do it, so `tests/test_docs.py` runs each in an empty folder and checks that it stays empty.

    python -m ver_cli.parsers --write docs/pipeline.md     # regenerate the page (tests/test_docs.py compares)

This is a library module of ver_cli, not a command: it has no cli() and no console script.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import importlib
import importlib.util
import io
import os
import sys
import tempfile
from pathlib import Path
from types import ModuleType

# (module of ver_cli, console command, title), in the order the pipeline runs them
PIPELINE = (
    ("make_scenes", "ver-make-scenes", "Scenes"),
    ("make_benchmark", "ver-make-benchmark", "Benchmark"),
    ("render_dataset", "ver-render", "Render"),
    ("fuse", "ver-fuse", "Fuse"),
    ("train_perception", "ver-train-perception", "Train perception"),
    ("eval_perception", "ver-eval-perception", "Evaluate perception"),
    ("export_views", "ver-export-views", "Export view features"),
    ("fit_threshold", "ver-fit-threshold", "Fit the threshold"),
    ("train_nav", "ver-train-nav", "Train navigation"),
    ("evaluate", "ver-evaluate", "Evaluate"),
    ("viewer", "ver-viewer", "Viewer"),
    ("demo", "ver-demo", "Demo"),
)
SCRIPT_DIRS = ("diagnostics", "benchmarks")        # their scripts' parsers are listed in part 2 of the page
REPO = Path(__file__).resolve().parents[1]
_PARSE_METHODS = ("parse_args", "parse_known_args", "parse_intermixed_args", "parse_known_intermixed_args")


@dataclasses.dataclass
class Parsed:
    """What a command's first parse made of an argv: `args` (a Namespace; for parse_known_args, a pair of it and
    the leftovers), or `status` (argparse's exit status: 2 for a refused argv, 0 for --help) and `message` (what
    argparse printed: usage and error, or the help)."""
    parser: argparse.ArgumentParser
    args: object = None
    status: int | None = None
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status is None


class _Parsed(BaseException):
    """Leaves main() right after its parse (BaseException: a main's `except Exception` does not catch it)."""

    def __init__(self, parsed: Parsed):
        super().__init__()
        self.parsed = parsed


@contextlib.contextmanager
def _patched_parsing():
    """While active, the outermost parse call of any ArgumentParser records its Parsed and raises _Parsed; the
    calls argparse makes inside it (parse_args calls parse_known_args; subparsers parse too) run unpatched."""
    originals = {name: getattr(argparse.ArgumentParser, name) for name in _PARSE_METHODS}
    depth = [0]

    def patch(name):
        original = originals[name]

        @functools.wraps(original)
        def parse(self, *a, **kw):
            if depth[0]:
                return original(self, *a, **kw)
            depth[0] += 1
            out, err = io.StringIO(), io.StringIO()
            try:
                with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                    parsed = Parsed(self, args=original(self, *a, **kw))
            except SystemExit as e:                  # argparse's error() and --help end in sys.exit
                status = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
                parsed = Parsed(self, status=status, message=(err.getvalue() + out.getvalue()).strip())
            finally:
                depth[0] -= 1
            raise _Parsed(parsed)
        return parse

    try:
        for name in _PARSE_METHODS:
            setattr(argparse.ArgumentParser, name, patch(name))
        yield
    finally:
        for name, original in originals.items():
            setattr(argparse.ArgumentParser, name, original)


def capture(main, argv=()) -> Parsed:
    """Run `main(list(argv))` up to its first parse and return what that parse made of argv; main() does nothing
    past it. A RuntimeError where main() returns without parsing."""
    with _patched_parsing():
        try:
            main(list(argv))
        except _Parsed as p:
            return p.parsed
    raise RuntimeError(f"{main.__module__}.main() returned without parsing its arguments")


def command_module(name: str) -> ModuleType:
    return importlib.import_module(f"ver_cli.{name}")


@functools.cache
def script_module(path: str) -> ModuleType:
    """A script of diagnostics/ or benchmarks/ (a path relative to the repository) imported under a private name,
    so its `if __name__ == "__main__"` block does not run; once per path."""
    spec = importlib.util.spec_from_file_location(f"_ver_script_{Path(path).stem}", REPO / path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def parse(target: str, argv=()) -> Parsed:
    """What the parser of `target` makes of `argv`: a command of ver_cli by its module name (`train_nav`) or a
    script by its path in the repository (`diagnostics/nav_errors.py`)."""
    module = script_module(target) if target.endswith(".py") else command_module(target)
    return capture(module.main, argv)


@functools.cache
def parser_of(target: str) -> argparse.ArgumentParser:
    return parse(target, []).parser


def scripts() -> list[str]:
    """The scripts of diagnostics/ and benchmarks/ that have a main(argv), as paths in the repository."""
    found = []
    for d in SCRIPT_DIRS:
        for p in sorted((REPO / d).glob("*.py")):
            if "\ndef main(" in p.read_text():
                found.append(f"{d}/{p.name}")
    return found


# ---- the page ------------------------------------------------------------------------------------------------

def first_paragraph(text: str | None) -> str:
    """The first paragraph of a description (lines up to the first blank one), joined into one line."""
    lines = []
    for line in (text or "").strip().splitlines():
        if not line.strip():
            break
        lines.append(line.strip())
    return " ".join(lines)


def _cell(text: str) -> str:
    """Text for a markdown table cell: one line, the pipes escaped, '<' shown (GitHub drops <scan> as a tag)."""
    return " ".join(text.split()).replace("|", "\\|").replace("<", "&lt;")


def _code(text: str) -> str:
    return f"`{text}`" if text else ""


def _value(action: argparse.Action) -> str:
    """What follows the flag: its metavar, else its choices, else the dest in capitals; with nargs marked."""
    if action.nargs == 0:
        return ""
    if action.metavar is not None:
        base = action.metavar if isinstance(action.metavar, str) else " ".join(action.metavar)
    elif action.choices is not None:
        base = "{" + ",".join(map(str, action.choices)) + "}"
    else:
        base = action.dest.upper() if action.option_strings else action.dest
    return {"+": f"{base} ...", "*": f"[{base} ...]", "?": f"[{base}]"}.get(action.nargs, base)


def _default(action: argparse.Action) -> str:
    if action.required and action.nargs not in ("*", "?"):     # argparse marks a `nargs="*"` positional required
        return "required"
    d = action.default
    if d is None or d is argparse.SUPPRESS:
        return ""
    if isinstance(action, argparse.BooleanOptionalAction) or action.nargs == 0:
        return "on" if d else "off"
    if isinstance(d, (list, tuple)):
        return _code(" ".join(map(str, d)) if action.nargs in ("+", "*") or isinstance(d, list)
                     else ",".join(map(str, d)))
    return _code(str(d))


def _help(action: argparse.Action, prog: str) -> str:
    """The help as argparse prints it (%(default)s and the like expanded), %(prog)s as `prog`, not this
    process's argv[0]."""
    return argparse.HelpFormatter(prog)._expand_help(action) if action.help else ""


def options_table(parser: argparse.ArgumentParser, prog: str) -> str:
    """A markdown table of every option and positional of `parser` but -h and the hidden ones."""
    rows = ["| option | value | default | help |", "|---|---|---|---|"]
    for a in parser._actions:
        if isinstance(a, argparse._HelpAction) or a.help == argparse.SUPPRESS:
            continue
        flags = ", ".join(f"`{s}`" for s in a.option_strings) or f"`{a.dest}` (positional)"
        rows.append(f"| {flags} | {_cell(_code(_value(a)))} | {_cell(_default(a))} | {_cell(_help(a, prog))} |")
    return "\n".join(rows)


HEADER = """# The pipeline's commands and their options

Generated from the commands' argparse parsers by `python -m ver_cli.parsers --write docs/pipeline.md`; do not edit
by hand (`tests/test_docs.py` fails when this page and the parsers differ). Each command runs as its console command
(`pip install -e .`) or from a clone as `python scripts/<name>.py`, with the same options."""


def render() -> str:
    """docs/pipeline.md: part 1, the 11 commands in pipeline order; part 2, the scripts of diagnostics/ and
    benchmarks/."""
    parts = [HEADER, "## Part 1: the pipeline"]
    for i, (name, console, title) in enumerate(PIPELINE, 1):
        p, module = parser_of(name), command_module(name)
        parts += [f"### {i}. {title}: `{console}` or `python scripts/{name}.py`",
                  f"{first_paragraph(p.description or module.__doc__)} The code: [ver_cli/{name}.py]"
                  f"(../ver_cli/{name}.py).",
                  options_table(p, console)]
    parts.append("## Part 2: diagnostics and benchmarks\n\nRun from a clone as `python PATH`.")
    for path in scripts():
        p = parser_of(path)
        parts += [f"### `{path}`", first_paragraph(p.description or script_module(path).__doc__),
                  options_table(p, Path(path).name)]
    return "\n\n".join(s for s in parts if s) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", metavar="PATH", help="write the page there (default: print it)")
    args = ap.parse_args(argv)
    text = render()
    if args.write is None:
        sys.stdout.write(text)
        return
    target = Path(args.write)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)                 # mkstemp makes it 0600; the page is an ordinary file
    os.replace(tmp, target)


if __name__ == "__main__":
    main()
