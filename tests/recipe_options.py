"""What the recipe scripts of experiments/ set, read without running them (for tests/test_departures.py).

`read_script` takes a script's config overrides `(model|loss|train|readout).KEY=VALUE` wherever they stand (inside
variables such as RECIPE=... too) and the flags of every command line of the COMMANDS, through the script's
variables (`X=${X:-default}`, `for X in ...`: every value a variable can take), its shell functions and their
arguments, and the functions of experiments/lib.sh where the script sources it. Each option comes back as a
`Setting`: its key (`model.depth_cue`; `--progress-cue` for `--no-progress-cue` too), its value in the type the
code gives it, ANY for a path (a value with a slash; on the page, an upper-case placeholder such as DIR), UNKNOWN
where the script leaves it to its caller. `code_default` is the code's default of a key: the `small` config's, or
the flag's parser default after the `small` preset.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import re
import shlex
from collections import defaultdict
from pathlib import Path

COMMANDS = ("train_nav", "evaluate", "train_perception", "eval_perception", "fit_threshold", "render_dataset")
# flags whose default train_nav derives from other flags, not from its parser or preset
DERIVED_DEFAULTS = {"--teacher": "first_visits"}    # train_nav.main: path under --fusion revisit, else first_visits

ANY = "<any value>"            # a placeholder of the page (DIR, W) or a path a script gives
UNKNOWN = "<unknown>"          # a value the script leaves to its caller or computes at run time
_UNSET = "\x1a"                # marks an unresolved shell reference while expanding


# ---------------------------------------------------------------------------------------------------------------
# The commands' options and the code's defaults


@functools.cache
def command_actions() -> dict[str, dict[str, argparse.Action]]:
    """{command: {option string: its argparse action}}, from each command's own parser (ver_cli.parsers)."""
    from ver_cli.parsers import parser_of

    return {name: {s: a for a in parser_of(name)._actions for s in a.option_strings} for name in COMMANDS}


@functools.cache
def small_config():
    from ver_model.config import load_config

    return load_config("small")


def _action(flag: str, command: str | None = None) -> argparse.Action | None:
    actions = command_actions()
    for cmd in ([command] if command else []) + list(COMMANDS):
        if flag in actions.get(cmd, {}):
            return actions[cmd][flag]
    return None


def is_config_key(key: str) -> bool:
    return re.fullmatch(r"(model|loss|train|readout)\.[a-z_0-9]+", key) is not None


def flag_key(flag: str, command: str | None = None) -> tuple[str, object]:
    """A flag as a key and the value it stands for alone: `--no-progress-cue` is (`--progress-cue`, False),
    `--no-volume-state` (a switch of its own) is (`--no-volume-state`, True); a flag that takes a value is
    (flag, None)."""
    action = _action(flag, command)
    if action is None:
        raise KeyError(flag)
    if isinstance(action, argparse.BooleanOptionalAction):
        return action.option_strings[0], not flag.startswith("--no-")
    if action.nargs == 0:
        return action.option_strings[0], action.const if action.const is not None else True
    return action.option_strings[0], None


def typed(key: str, words: list[str], command: str | None = None):
    """The value `words` give option `key`, in the type the code gives it (ANY for a placeholder or a path,
    UNKNOWN for what the script cannot say)."""
    if any(_UNSET in w or "$" in w for w in words):
        return UNKNOWN
    if any("/" in w or re.fullmatch(r"[A-Z][A-Z_]*", w) for w in words):
        return ANY
    if is_config_key(key):
        from ver_model.config import ConfigError, _coerce

        section, field = key.split(".")
        old = getattr(getattr(small_config(), section, None), field, None)
        try:
            return _coerce(old, words[0]) if section != "readout" else float(words[0])
        except (ConfigError, ValueError, TypeError):
            return words[0]
    action = _action(key, command)
    convert = action.type or str
    try:
        if action.nargs in ("+", "*"):
            return tuple(convert(w) for w in words)
        return convert(words[0])
    except (argparse.ArgumentTypeError, ValueError, TypeError):
        return words[0]


def code_default(key: str, command: str | None = None):
    """The code's default of `key`: the `small` config's, or the flag's parser default after the `small` preset."""
    if is_config_key(key):
        section, field = key.split(".")
        value = getattr(getattr(small_config(), section, None), field, None)
    elif key in DERIVED_DEFAULTS:
        value = DERIVED_DEFAULTS[key]
    else:
        from ver_model.nav_setup import PRESETS

        action = _action(key, command)
        value = action.default
        if value is None and action.dest in PRESETS["small"]:
            value = PRESETS["small"][action.dest]
        if action.nargs == 0 or isinstance(action, argparse.BooleanOptionalAction):
            value = bool(value)
    return tuple(value) if isinstance(value, list) else value


def same(a, b) -> bool:
    return a is not UNKNOWN and b is not UNKNOWN and (a == b if ANY not in (a, b) else a is b)


def show(value) -> str:
    return " ".join(map(str, value)) if isinstance(value, tuple) else str(value)


# ---------------------------------------------------------------------------------------------------------------
# What a recipe script sets


@dataclasses.dataclass(frozen=True)
class Setting:
    script: str        # the script's file name
    command: str       # the command that takes it
    key: str           # `model.depth_cue`, `--fusion`, `--progress-cue` for --no-progress-cue too
    value: object      # typed, ANY or UNKNOWN
    text: str          # as the script writes it, for messages


def _uncomment(line: str) -> str:
    quote = None
    for i, c in enumerate(line):
        if quote:
            quote = None if c == quote else quote
        elif c in "'\"":
            quote = c
        elif c == "#" and (i == 0 or line[i - 1].isspace()) and line[i - 1:i + 1] != "$#":
            return line[:i]
    return line


def logical_lines(text: str) -> list[str]:
    """The script's lines with comments and here-documents dropped and continuation lines joined."""
    out, buf, heredoc = [], "", None
    for raw in text.splitlines():
        if heredoc:
            heredoc = None if raw.strip() == heredoc else heredoc
            continue
        line = _uncomment(raw).rstrip()
        m = re.search(r"<<-?\s*['\"]?(\w+)['\"]?", line)
        if m:
            heredoc = m.group(1)
        if line.endswith("\\"):
            buf += line[:-1] + " "
            continue
        out.append(buf + line)
        buf = ""
    return out + ([buf] if buf else [])


def split_functions(lines: list[str]) -> tuple[list[str], dict[str, list[str]]]:
    """(the lines outside shell functions, {function: its body's lines})."""
    top, funcs, name = [], {}, None
    for line in lines:
        if name is not None:
            if line.strip() == "}":
                name = None
            else:
                funcs[name].append(line)
            continue
        m = re.match(r"\s*(?:function\s+)?(\w+)\s*\(\)\s*\{(.*)$", line)
        if not m:
            top.append(line)
        elif m.group(2).strip().endswith("}"):
            funcs[m.group(1)] = [m.group(2).strip()[:-1]]
        else:
            name = m.group(1)
            funcs[name] = [m.group(2)] if m.group(2).strip() else []
    return top, funcs


def _words(text: str) -> list[str]:
    try:
        return shlex.split(text)
    except ValueError:
        return text.split()


def _bind(line: str, args: list[str]) -> str:
    """A function body's line with a call's arguments in place of "$1", $2, "${@:3}", "$@": a quoted reference one
    word, an unquoted one split into words, as the shell does."""
    def arg(n: int) -> str:
        return args[n - 1] if 0 < n <= len(args) else ""

    def rest(m: re.Match) -> list[str]:
        return args[int(m.group(1) or 1) - 1:]

    line = re.sub(r'"\$\{@:(\d+)\}"|"\$\{?@\}?"', lambda m: " ".join(shlex.quote(a) for a in rest(m)), line)
    line = re.sub(r"\$\{@:(\d+)\}|\$\{?[@*]\}?", lambda m: " ".join(rest(m)), line)
    line = re.sub(r'"\$\{?(\d)\}?"', lambda m: shlex.quote(arg(int(m.group(1)))), line)
    return re.sub(r"\$\{(\d)\}|\$(\d)", lambda m: arg(int(m.group(1) or m.group(2))), line)


_SUBST = r"\$\((?:[^()]|\([^()]*\))*\)"              # $(...), one level of parentheses inside
_ASSIGN = re.compile(r"(?:^|[\s;|&(])(?:local\s+|export\s+)?([A-Za-z_]\w*)="
                     r"(\"[^\"]*\"|'[^']*'|(?:\$\{[^}]*\}|" + _SUBST + r"|[^\s;|&)])*)")
_FOR = re.compile(r"\bfor\s+(\w+)\s+in\s+(.*?)\s*(?:;\s*do\b|$)")
_REF = re.compile(r"\$\{([^}]*)\}|(" + _SUBST + r")|\$([A-Za-z_]\w*|[0-9@*#?])")


class Shell:
    """A script's variables and functions, and every text a line of it can become."""

    def __init__(self, lines: list[str]):
        self.top, self.funcs = split_functions(lines)
        self.env: dict[str, list[str]] = defaultdict(list)   # {name: every text assigned to it}
        for line in lines:
            for m in _ASSIGN.finditer(line):
                value = m.group(2)
                quoted = value[:1] in "\"'" and value[-1:] == value[:1] and len(value) > 1
                value = value[1:-1] if quoted else value
                if value in (f"${m.group(1)}", f"${{{m.group(1)}}}"):
                    continue                 # `X=$X cmd`: X passed on to a command as it is, no new value
                self.env[m.group(1)].append(value)
        for line in lines:                                    # `for X in a b c`: each word a value of X
            for m in _FOR.finditer(line):
                for text in self.expand(m.group(2)):
                    self.env[m.group(1)].extend(_words(text))

    def expand(self, text: str, stack: tuple[str, ...] = (), limit: int = 4096) -> list[str]:
        """Every text `text` can become: each value of a variable with several, each echo of a function."""
        m = _REF.search(text)
        if m is None:
            return [text]
        heads = self._substitution(m.group(2)[2:-1], stack) if m.group(2) else self._reference(m, stack)
        tails = self.expand(text[m.end():], stack, limit)
        return list(dict.fromkeys(text[:m.start()] + h + t for h in heads for t in tails))[:limit]

    def _reference(self, m: re.Match, stack: tuple[str, ...]) -> list[str]:
        if m.group(3):
            name, op, word = m.group(3), "", ""
        else:
            mm = re.fullmatch(r"(\w+)(?:(:?[-+=?])(.*))?", m.group(1), re.S)
            if mm is None:                    # ${@:2}, ${#x}, ${a[0]}: the script's arguments, a length, an array
                return [""] if m.group(1)[:1] in "@*" else [_UNSET]
            name, op, word = mm.group(1), mm.group(2) or "", mm.group(3) or ""
        if name in ("@", "*"):
            return [""]                       # the script's own arguments: not known here
        if name.isdigit() or name in ("#", "?"):
            return [_UNSET]
        values = [] if name in stack or name not in self.env else \
            [v for raw in self.env[name] for v in self.expand(raw, stack + (name,))]
        if op.endswith("+"):                 # ${X:+word}: word where X has a value, else nothing
            return list(dict.fromkeys(w for v in (values or [""]) for w in (self.expand(word, stack) if v else [""])))
        if op.endswith(("-", "=")):          # ${X:-word}: X's value, or word where X is unset (or, with :, empty)
            fallback = [v for v in values if v or not op.startswith(":")]
            return list(dict.fromkeys(fallback + (self.expand(word, stack) if len(fallback) < len(values) or
                                                  not values else [])))
        return values or ([""] if name in stack else [_UNSET])

    def _substitution(self, inner: str, stack: tuple[str, ...]) -> list[str]:
        """$(F ARGS) for a function F of the script: what its echo commands print (`smoke a b` of lib.sh: a or b);
        any other command's output is not known here."""
        out = []
        for call in self.expand(inner, stack):
            words = _words(call)
            if not words or words[0] not in self.funcs:
                return [_UNSET]
            for line in self.funcs[words[0]]:
                for cmd in simple_commands(_bind(line, words[1:])):
                    if cmd.split()[0] == "echo":
                        out += [" ".join(_words(t)) for t in self.expand(cmd[4:].strip(), stack)]
        return list(dict.fromkeys(out)) or [_UNSET]


_CMD = re.compile(r"(?:scripts/|ver_cli[./])(" + "|".join(COMMANDS) + r")(?:\.py)?(?=\s|$)|\bver-(train-nav|evaluate|"
                  r"train-perception|eval-perception|fit-threshold|render)(?=\s|$)")
_CONSOLE = {"train-nav": "train_nav", "evaluate": "evaluate", "train-perception": "train_perception",
            "eval-perception": "eval_perception", "fit-threshold": "fit_threshold", "render": "render_dataset"}
_OVERRIDE = re.compile(r"(?<![\w.$])((?:model|loss|train|readout)\.[a-z_0-9]+)=((?:" + _SUBST + r"|\S)*)")


def simple_commands(line: str) -> list[str]:
    """A line's simple commands: split at ;; ; && || | and stripped of case labels and keywords."""
    out = []
    for part in re.split(r";;|&&|\|\||;|\|", line):
        part = part.strip()
        while True:
            stripped = re.sub(r"^(?:[\w*|-]+\)\s+|(?:do|then|else|elif|if|while|until|\{|\()\s+)", "", part)
            if stripped == part:
                break
            part = stripped
        if part:
            out.append(part)
    return out


def _flags(script: str, command: str, words: list[str], problems: list[str]) -> list[Setting]:
    actions = command_actions()[command]
    out, i = [], 0
    while i < len(words):
        word = words[i]
        i += 1
        if word in (">", ">>", "<", "2>&1", "&") or re.match(r"\d?>", word):
            break
        if not word.startswith("--"):
            continue                          # positionals: train_perception's overrides, read apart
        flag, eq, inline = word.partition("=")
        if flag not in actions:
            problems.append(f"experiments/{script}: {flag} is no flag of {command}")
            continue
        action = actions[flag]
        if action.nargs == 0:
            values = []
        elif eq:
            values = [inline]
        elif action.nargs in ("+", "*"):
            values = []
            while i < len(words) and not words[i].startswith("--") and not re.match(r"\d?>", words[i]):
                values.append(words[i])
                i += 1
        else:
            values = words[i:i + 1]
            i += 1
        key, alone = flag_key(flag, command)
        value = alone if alone is not None else typed(key, values, command)
        out.append(Setting(script, command, key, value, " ".join([flag] + values)))
    return out


def read_script(path: Path) -> tuple[set[Setting], list[str]]:
    """(what the script sets, the problems found: flags no command has)."""
    text = path.read_text()
    if re.search(r"^\s*(?:source|\.)\s+.*\blib\.sh", text, re.M) and (path.parent / "lib.sh").is_file():
        text = (path.parent / "lib.sh").read_text() + "\n" + text
    lines = logical_lines(text)
    shell = Shell(lines)
    settings, problems = set(), []
    for line in lines:                       # overrides wherever they stand
        for m in _OVERRIDE.finditer(line):
            raw = m.group(2).strip("\"'")
            while raw.count("}") > raw.count("{"):
                raw = raw[:raw.rindex("}")]
            for value in shell.expand(raw):
                value = value.strip("\"'")
                settings.add(Setting(path.name, "train_perception", m.group(1), typed(m.group(1), [value]),
                                     f"{m.group(1)}={value}"))

    def walk(body: list[str], depth: int) -> None:
        for line in body:
            for cmd in simple_commands(line):
                name = cmd.split()[0]
                if name in shell.funcs and depth < 4:
                    for call in shell.expand(cmd):
                        walk([_bind(b, _words(call)[1:]) for b in shell.funcs[name]], depth + 1)
                    continue
                m = _CMD.search(cmd)
                if m is not None:
                    command = m.group(1) or _CONSOLE[m.group(2)]
                    for expanded in shell.expand(cmd[m.end():]):
                        settings.update(_flags(path.name, command, _words(expanded), problems))

    walk(shell.top, 0)
    return settings, sorted(set(problems))
