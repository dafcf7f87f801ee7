"""The checks tests/test_docs.py runs on the markdown pages: each takes a page's text (and where needed the
repository root) and returns the Problems it finds, each naming the file, the line and the fix.

Markdown is read line by line: fenced code blocks (``` or ~~~) are code; ATX headings (`# ...`) are headings;
a line starting with `|` is a table row. That is all the pages use."""
from __future__ import annotations

import dataclasses
import glob
import re
import shlex
import urllib.parse
from pathlib import Path

# ---- reading markdown ------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Problem:
    file: str
    line: int
    message: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}: {self.message}"


@dataclasses.dataclass(frozen=True)
class Line:
    number: int          # 1-based
    text: str
    fence: str | None    # the info string ("bash", "" ...) of the code block the line is in; None: not code


_FENCE = re.compile(r"^\s*(```+|~~~+)\s*([\w+-]*)")


def lines(text: str) -> list[Line]:
    """Every line with the code block it lies in; the fence lines themselves count as code."""
    out, fence, marker = [], None, ""
    for i, t in enumerate(text.splitlines(), 1):
        m = _FENCE.match(t)
        if fence is None and m:
            fence, marker = m.group(2).lower(), m.group(1)
            out.append(Line(i, t, fence))
        elif fence is not None and m and t.strip().startswith(marker) and not m.group(2):
            out.append(Line(i, t, fence))
            fence = None
        else:
            out.append(Line(i, t, fence))
    return out


_SPAN = re.compile(r"(`+)(.+?)(?<!`)\1(?!`)")


def code_spans(text: str) -> list[str]:
    """The inline code spans of one line, their backticks removed."""
    return [m.group(2).strip() for m in _SPAN.finditer(text)]


def without_code_spans(text: str) -> str:
    return _SPAN.sub(" ", text)


# ---- links -----------------------------------------------------------------------------------------------------

_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]*)>?(?:\s+[\"'][^\"']*[\"'])?\s*\)")
_REF_DEF = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s|$)")
_HTML = re.compile(r"<(?:a|img)\b[^>]*?\b(?:href|src)\s*=\s*[\"']([^\"']+)[\"']", re.I)
_SCHEME = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")


def links(text: str) -> list[tuple[int, str]]:
    """(line, target) of every markdown link and image, reference definition and <a href>/<img src>, outside
    code blocks and code spans."""
    found = []
    for ln in lines(text):
        if ln.fence is not None:
            continue
        t = without_code_spans(ln.text)
        found += [(ln.number, m.group(1)) for m in _LINK.finditer(t)]
        found += [(ln.number, m.group(1)) for m in _HTML.finditer(t)]
        if m := _REF_DEF.match(t):
            found.append((ln.number, m.group(1)))
    return found


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: the rendered text (code, links and emphasis marks dropped), lowercased,
    every character but letters, digits, spaces, '-' and '_' removed, spaces made '-'."""
    t = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)    # a link: its text
    t = re.sub(r"<[^>]+>", "", t).replace("`", "").replace("*", "")
    t = re.sub(r"(?<!\w)_+|_+(?!\w)", "", t)                      # _emphasis_, not snake_case
    return re.sub(r"[^\w\- ]", "", t.strip().lower()).replace(" ", "-")


_HEADING = re.compile(r"^\s{0,3}(#{1,6})\s+(.*?)(?:\s+#+)?\s*$")


def headings(text: str) -> list[tuple[int, int, str]]:
    """(line, level, text) of every ATX heading outside code blocks."""
    return [(ln.number, len(m.group(1)), m.group(2)) for ln in lines(text)
            if ln.fence is None and (m := _HEADING.match(ln.text))]


def anchors(text: str) -> set[str]:
    """Every anchor a page has: its headings' slugs (a repeated one also as slug-1, slug-2, ...) and explicit
    id=/name= anchors."""
    seen: dict[str, int] = {}
    out = set()
    for _, _, h in headings(text):
        s = slug(h)
        out.add(f"{s}-{seen[s]}" if s in seen else s)
        seen[s] = seen.get(s, 0) + 1
    out |= set(re.findall(r"<a\b[^>]*\b(?:name|id)\s*=\s*[\"']([^\"']+)[\"']", text, re.I))
    return out


def check_links(path: Path, root: Path, check_anchor=lambda target: True) -> list[Problem]:
    """Every relative link of the page at `path` names an existing file (or folder), and every `#anchor` into a
    markdown page (itself included) one of its headings, where `check_anchor(target page)` says to check it.
    Web and mail links (any scheme:) are not followed."""
    text = path.read_text()
    rel = path.relative_to(root).as_posix()
    problems, known = [], {}
    for line, target in links(text):
        if not target or _SCHEME.match(target):
            continue
        file, _, anchor = target.partition("#")
        file = urllib.parse.unquote(file)
        dest = (root / file.lstrip("/")) if file.startswith("/") else (path.parent / file) if file else path
        if not dest.exists():
            problems.append(Problem(rel, line, f"the link ({target}) names {file}, which does not exist: fix the "
                                               "path (relative to this page) or remove the link"))
        elif anchor and dest.is_file() and dest.suffix == ".md" and check_anchor(dest):
            if dest not in known:
                known[dest] = anchors(dest.read_text())
            if urllib.parse.unquote(anchor).lower() not in known[dest]:
                problems.append(Problem(rel, line, f"the link ({target}) names the section #{anchor}, which "
                                                   f"{dest.relative_to(root).as_posix()} has no heading for: "
                                                   "use the slug of one of its headings (lowercase, spaces to '-', "
                                                   "punctuation dropped)"))
    return problems


# ---- repository paths in backticks -----------------------------------------------------------------------------

TOP_FOLDERS = ("ver_sim/", "ver_model/", "ver_cli/", "scripts/", "benchmarks/", "diagnostics/", "experiments/",
               "tests/", "docs/", "zoo/")
TOP_FILES = ("Makefile", "pyproject.toml", "LICENSE", "CITATION.cff", "README.md")
_PLACEHOLDER = re.compile(r"[<>{}$]|\.\.\.")


def repo_path(token: str) -> str | None:
    """The repository path a token of a code span names, or None: it starts with a top-level folder or is a
    top-level file; trailing punctuation and a `:line` (or `:name`) suffix are dropped. A token with a placeholder
    (<scan>, {a,b}, $VAR, ...) names no one path and gives None."""
    t = token.strip("\"'").lstrip("(")
    t = t.split(":", 1)[0].rstrip(".,;)")
    if _PLACEHOLDER.search(t):
        return None
    if t in TOP_FILES or t.startswith(TOP_FOLDERS):
        return t
    return None


def check_paths(path: Path, root: Path) -> list[Problem]:
    """Every repository path named in a code span (outside code blocks) exists; a glob pattern matches a file."""
    rel = path.relative_to(root).as_posix()
    problems = []
    for ln in lines(path.read_text()):
        if ln.fence is not None:
            continue
        for span in code_spans(ln.text):
            for token in span.split():
                p = repo_path(token)
                if p is None:
                    continue
                hit = glob.glob(str(root / p)) if any(c in p for c in "*?[") else (root / p).exists()
                if not hit:
                    problems.append(Problem(rel, ln.number, f"`{span}` names {p}, which does not exist: fix the "
                                                            "path, or write a placeholder as <name>"))
    return problems


# ---- command lines in code blocks ------------------------------------------------------------------------------

SHELL_FENCES = ("bash", "sh", "shell", "console", "")
_ASSIGN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*=")
_PYTHON = re.compile(r"^(?:\S*/)?python(?:3(?:\.\d+)?)?$|^\$\(?PY\)?$")
_ANGLE = re.compile(r"<[^<>\s]+>|<[a-z][a-z ]*>")
_VAR = re.compile(r"\$\{?[A-Za-z_][A-Za-z0-9_]*\}?")
_SEPARATORS = {"&&", "||", ";", "|", "&"}
_REDIRECT = re.compile(r"^\d?>>?(&\d)?$|^<$")
DUMMY = "1"                   # what a $VAR or <name> becomes: an int, a float, a path, a seed


@dataclasses.dataclass(frozen=True)
class Command:
    line: int            # where it starts
    text: str            # as written, continuations joined
    target: str | None   # a ver_cli module name or a script path; None: not a pipeline command
    argv: tuple[str, ...] = ()
    skipped: str = ""    # why it is not parsed ("" : it is)


def shell_lines(text: str) -> list[tuple[int, str]]:
    """(first line, logical line) of the shell code blocks: backslash continuations joined, `$ ` prompts
    dropped."""
    out, pending, start = [], "", 0
    for ln in lines(text):
        if ln.fence is None or ln.fence not in SHELL_FENCES or _FENCE.match(ln.text):
            continue
        t = re.sub(r"^\s*\$\s+", "", ln.text) if not pending else ln.text
        if not pending:
            start = ln.number
        if t.rstrip().endswith("\\"):
            pending += t.rstrip()[:-1] + " "
            continue
        out.append((start, pending + t))
        pending = ""
    return out


def _target(words: list[str], commands: dict[str, str]) -> tuple[str | None, list[str]]:
    """The pipeline command (or script) a simple command runs and its arguments; (None, []) for any other."""
    while words and (_ASSIGN.match(words[0]) or words[0] in ("env", "time", "exec")):
        words = words[1:]
    if words[:1] == ["nice"]:
        words = words[3:] if words[1:2] == ["-n"] else words[1:]
    if not words:
        return None, []
    head, rest = words[0], words[1:]
    if head in commands:
        return commands[head], rest
    if head.startswith("ver-"):                           # no console command of that name: reported as such
        return head, rest
    if head == "torchrun":
        while rest and not (rest[0].endswith(".py") or rest[0] == "-m"):
            rest = rest[1:]
    elif _PYTHON.match(head):
        while rest and rest[0] in ("-u", "-O", "-B"):
            rest = rest[1:]
    else:
        return None, []
    if rest[:1] == ["-m"] and len(rest) > 1:
        module = rest[1]
        return (module.split(".", 1)[1], rest[2:]) if module.startswith("ver_cli.") else (None, [])
    if rest and rest[0].endswith(".py"):
        script = rest[0].removeprefix("./")
        m = re.fullmatch(r"(?:scripts|ver_cli)/(\w+)\.py", script)
        if m:
            return m.group(1), rest[1:]
        if script.startswith(("diagnostics/", "benchmarks/")):
            return script, rest[1:]
    return None, []


def _simplify(args: list[str]) -> tuple[list[str], str]:
    """Arguments as a parser should see them: an optional group [--flag VALUE] opened (one holding '...' dropped),
    a|b|c the first of its choices. -> (args, why they cannot be parsed: "" when they can)."""
    out: list[str] = []
    group: list[str] | None = None
    depth = 0
    for a in args:
        if group is None and a.startswith("["):
            group, depth = [], 0
        if group is None:
            if "..." in a or "\u2026" in a:
                return out, "a '...' stands for arguments left out"
            out.append(a.split("|")[0])
            continue
        group.append(a)
        depth += a.count("[") - a.count("]")
        if depth <= 0:                                    # the group closes: [--a 1] -> --a 1
            if not any("..." in g or "\u2026" in g for g in group):
                group[0] = group[0][1:]
                group[-1] = group[-1][:-1]
                out += [g.split("|")[0] for g in group if g]
            group = None
    return out, "an unclosed [" if group is not None else ""


def commands_in(text: str, commands: dict[str, str]) -> list[Command]:
    """Every pipeline command of the page's shell code blocks (`commands`: console name -> module). Comments are
    dropped; a $VAR or <name> becomes DUMMY; redirections are dropped."""
    found = []
    for start, line in shell_lines(text):
        filled = _VAR.sub(DUMMY, _ANGLE.sub(DUMMY, line))
        try:
            words = shlex.split(filled, comments=True)
        except ValueError as e:                           # an unclosed quote
            found.append(Command(start, line.strip(), "?", skipped=f"shlex cannot split it: {e}"))
            continue
        simple: list[list[str]] = [[]]
        for w in words:
            if w in _SEPARATORS:
                simple.append([])
            else:
                simple[-1].append(w)
        for words in simple:
            words = [w for i, w in enumerate(words) if not _REDIRECT.match(w)
                     and not (i and _REDIRECT.match(words[i - 1]))]
            target, args = _target(words, commands)
            if target is None:
                continue
            args, why = _simplify(args)
            found.append(Command(start, line.strip(), target, tuple(args), why))
    return found


# ---- budgets and labels ----------------------------------------------------------------------------------------

_LIST_ITEM = re.compile(r"^\s*(?:[-*+]|\d+[.)])\s+")
ABBREVIATIONS = ("e.g.", "i.e.", "Eq.", "Eqs.", "et al.", "Fig.", "Figs.", "Sec.", "Tab.", "vs.", "cf.", "approx.",
                 "resp.", "No.")
_SENTENCE_END = re.compile(r"(?<=[.?!])[\"')\]*_`]*\s+(?=[\"'(\[*_]*[A-Z]|`)")     # `code` may start one too


def paragraphs(text: str) -> list[tuple[int, str]]:
    """(first line, text) of every paragraph of prose: lines between blank lines, outside code blocks, tables,
    headings and HTML comments; a list item starts a paragraph of its own; '>' quote marks dropped."""
    out: list[tuple[int, list[str]]] = []
    open_ = False
    in_comment = False
    for ln in lines(text):
        t = ln.text.strip()
        if in_comment or t.startswith("<!--"):
            in_comment = "-->" not in t
            open_ = False
            continue
        t = re.sub(r"^(>\s?)+", "", t)
        if ln.fence is not None or not t or t.startswith("|") or _HEADING.match(t) or re.fullmatch(r"[-*_ ]{3,}", t):
            open_ = False
            continue
        if not open_ or _LIST_ITEM.match(ln.text):
            out.append((ln.number, []))
            open_ = True
        out[-1][1].append(t)
    return [(n, " ".join(ts)) for n, ts in out]


def _prose(text: str) -> str:
    """A paragraph as read: links as their text, list marks dropped."""
    return _LIST_ITEM.sub("", re.sub(r"!?\[((?:[^\[\]]|\[[^\]]*\])*)\]\([^)]*\)", r"\1", text))


def sentences(text: str) -> list[str]:
    """A paragraph's sentences: split after '.', '?' or '!' and space before a capital, but not after the
    abbreviations (e.g., i.e., Eq., et al., Fig. ...)."""
    out, start = [], 0
    for m in _SENTENCE_END.finditer(text):
        before = text[start:m.start()]
        if any(before.endswith(a) for a in ABBREVIATIONS) or re.search(r"(?:^|\s)[A-Z]\.$", before):
            continue                                      # an abbreviation or an initial (J. Smith)
        out.append(text[start:m.start()].strip())
        start = m.end()
    out.append(text[start:].strip())
    return [s for s in out if s]


def check_prose(path: Path, root: Path, max_sentence: int = 60, max_paragraph: int = 150) -> list[Problem]:
    rel = path.relative_to(root).as_posix()
    problems = []
    for line, para in paragraphs(path.read_text()):
        text = _prose(para)
        n = len(text.split())
        if n > max_paragraph:
            problems.append(Problem(rel, line, f"a paragraph of {n} words (at most {max_paragraph}), "
                                               f"\"{' '.join(text.split()[:8])} ...\": split it, or make it a list"))
        for s in sentences(text):
            if (k := len(s.split())) > max_sentence:
                problems.append(Problem(rel, line, f"a sentence of {k} words (at most {max_sentence}), "
                                                   f"\"{' '.join(s.split()[:8])} ...\": split it"))
    return problems


LABELS = (
    (r"\bissues? #?\d+", re.I),
    (r"\brule \d+", re.I),
    (r"\bhold4\b", re.I),
    (r"\bF60\b", 0), (r"\bF422\b", 0), (r"\bC422\b", 0), (r"\bC60\b", 0),
    (r"\bH2\b", 0), (r"\bH3\b", 0), (r"\bLC720\b", 0),
    (r"out/runs\w*", 0),
    (r"\bsessions?\b", re.I),
    (r"No GPU was lent", re.I),
)


def check_labels(path: Path, root: Path) -> list[Problem]:
    """No internal label (an issue or rule number, a run's code name, a working folder, the work sessions) anywhere
    in the page, code blocks included: a reader outside the project cannot look them up."""
    rel = path.relative_to(root).as_posix()
    problems = []
    for i, t in enumerate(path.read_text().splitlines(), 1):
        for pattern, flags in LABELS:
            for m in re.finditer(pattern, t, flags):
                problems.append(Problem(rel, i, f"'{m.group(0)}' is an internal label: say what it stands for "
                                                "(the result, the run, the reason) instead"))
    return problems


def check_budget(path: Path, root: Path, max_lines: int, max_words: int) -> list[Problem]:
    text = path.read_text()
    rel = path.relative_to(root).as_posix()
    n_lines, n_words = len(text.splitlines()), len(text.split())
    problems = []
    if n_lines > max_lines:
        problems.append(Problem(rel, max_lines + 1, f"{n_lines} lines (at most {max_lines}): move detail to docs/"))
    if n_words > max_words:
        problems.append(Problem(rel, 1, f"{n_words} words (at most {max_words}): move detail to docs/"))
    return problems


def check_commands(path: Path, root: Path, commands: dict[str, str], parse) -> list[Problem]:
    """Every pipeline command of the page's shell code blocks is one its parser takes (`parse(target, argv)`: a
    ver_cli.parsers.Parsed); where the page has such commands, at least one is parsed, not skipped."""
    rel = path.relative_to(root).as_posix()
    problems = []
    found = commands_in(path.read_text(), commands)
    for c in found:
        if c.skipped:
            continue
        file = c.target if c.target.endswith(".py") else f"ver_cli/{c.target}.py"
        if not (root / file).is_file():
            problems.append(Problem(rel, c.line, f"`{c.text}` runs {c.target}, which is no command or script of the "
                                                 "repository: fix the name"))
            continue
        got = parse(c.target, c.argv)
        if not got.ok:
            why = got.message.strip().splitlines()[-1] if got.message.strip() else f"exit status {got.status}"
            problems.append(Problem(rel, c.line, f"`{c.text}` is refused by its parser ({why}): fix the command "
                                                 "to the options of docs/pipeline.md"))
    if found and all(c.skipped for c in found):
        problems.append(Problem(rel, found[0].line, f"none of the {len(found)} commands is parsed (each is skipped: "
                                                    f"{found[0].skipped}): write at least one in full"))
    return problems
