"""docs/departures.md against the recipes (experiments/*.sh) and the code's defaults.

The page's tables list every departure from the paper and its released code. These tests read every recipe script
(experiments/*.sh but lib.sh, which the others source) for the options it sets (tests/recipe_options.py: the config
overrides anywhere in the script, the flags of its command lines), then hold every row of the page to them:
- a script that sets one of the row's options to a form other than the row's default must be named in the row's
  "in the recipes" cell;
- a script that cell names must set one of them to such a form;
and every option a script sets to a form other than the code's default must appear in some row, unless ALLOWED says
it is no departure. The defaults the page names ("here, by default") must be the code's: the `small` config for
`model.`, `loss.` and `train.` keys, the parsers and the `small` preset for flags.

A row's options are the backticked tokens (`key=value`, `--flag value`) of its "where", "here, by default", "in the
recipes" and "the paper's form" cells; the values of the "here, by default" cell are its defaults; an upper-case word
(DIR, FILE, W) is a placeholder for any value, and a path in a script (a value with a slash) matches it. The
page's links, paths, prose budget and labels are checked with every page's by tests/test_docs.py.
"""
from __future__ import annotations

import dataclasses
import functools
import re
from collections import defaultdict
from pathlib import Path

from tests.recipe_options import (ANY, COMMANDS, UNKNOWN, Setting, code_default, flag_key, is_config_key, read_script,
                                  same, show, small_config, typed)

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "departures.md"
EXPERIMENTS = REPO / "experiments"
COLUMNS = ("where", "the paper (released code)", "here, by default", "in the recipes", "the paper's form", "evidence")
OPTION_COLUMNS = ("where", "here, by default", "in the recipes", "the paper's form")
PARTS = ("Simulator and labels", "Perception", "Navigation", "Evaluation")

# Options a recipe may set that are no departure: they say how long a run lasts, where it reads and writes, with
# which seed, threads and device, or what is scored, not what the model is or how it learns. The key, then the
# commands it is allowed for (None: every command).
ALLOWED: dict[str, set[str] | None] = {
    # budgets: the steps or minutes of a training run
    "train.steps": None, "train.time_limit_min": None, "--pretrain-steps": None, "--time-limit": None,
    # perception's learning-rate schedule: the paper gives none; the released code warms up and decays by a
    # cosine, as the recipes do
    "train.warmup": None, "train.schedule": None,
    # seeds, threads, processes, devices and their precision
    "train.seed": None, "--seed": None, "--threads": None, "--workers": None, "train.workers": None,
    "--device": None, "--amp": None, "train.amp": None, "--check-sync": None, "train.check_sync": None,
    # logging and checkpoints
    "train.log_every": None, "train.ckpt_every": None,
    # what is read and written, and under which name
    "--data": None, "--out": None, "--ckpt": None, "--name": None, "--vocab": None, "--overwrite": None,
    "--fresh": None, "--trajectories": None, "--episodes": None, "--connectivity": None, "--bboxes": None,
    "--prior-data": None,
    # what is scored or exported: the split, the scans, the datasets and agents evaluated, how many at a time
    "--split": None, "--scans": None, "--limit": None, "--partial": None, "--shard": None, "--verify": None,
    "--trace": None, "--export-features": None,
    "--dataset": {"evaluate"}, "--agent": {"evaluate"}, "--batch": {"evaluate"},
    # fit_threshold's reports: its grid, its diagnostics, the level it fits at (--save-best and --per-class, which
    # change how a checkpoint is read, are a row)
    "--thresholds": None, "--by-visibility": None, "--class-adjust": None, "--level": {"fit_threshold"},
    # live mode: the same VER computed at every step instead of read from an export
    "--perception": None, "--view-size": None,
}


# ---------------------------------------------------------------------------------------------------------------
# The page's tables


@dataclasses.dataclass
class Row:
    part: str
    name: str                      # the "where" cell in words
    cells: dict[str, str]
    keys: set[str]                 # every option the row names
    defaults: dict[str, object]    # the values its "here, by default" cell gives
    scripts: set[str]              # the scripts its "in the recipes" cell names

    def default(self, key: str, command: str | None = None):
        return self.defaults[key] if key in self.defaults else code_default(key, command)


def options(code: str) -> list[tuple[str, list[str], str]]:
    """The options in one backticked token: [(key, value words, the flag as written)]."""
    words, out, i = code.split(), [], 0
    while i < len(words):
        word = words[i]
        i += 1
        key, eq, value = word.partition("=")
        if is_config_key(key):
            out.append((key, [value] if eq else [], word))
        elif word.startswith("--") and len(word) > 2:
            values = []
            while i < len(words) and not words[i].startswith("--") and not is_config_key(words[i].split("=")[0]):
                values.append(words[i])
                i += 1
            out.append((word, values, word))
    return out


def read_tables(markdown: str) -> tuple[list[Row], list[str]]:
    """(the rows of every table, the problems found: a header not COLUMNS, a flag no command has)."""
    rows, problems, part, header = [], [], None, None
    for line in markdown.splitlines():
        if line.startswith("## "):
            part, header = line[3:].strip(), None
        elif line.startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if header is None:
                header = tuple(c.lower() for c in cells)
                if header != COLUMNS:
                    problems.append(f"{part}: the table's columns are {header}, not {COLUMNS}")
            elif not set(line) <= set("|-: "):
                row = dict(zip(header, cells))
                name = re.sub(r"\s*\([^()]*`[^()]*\)", "", row.get("where", "")).replace("`", "").strip()
                keys, defaults = set(), {}
                for column in OPTION_COLUMNS:
                    for code in re.findall(r"`([^`]*)`", row.get(column, "")):
                        for key, values, written in options(code):
                            if not is_config_key(key):
                                try:
                                    key, alone = flag_key(key)
                                except KeyError:
                                    problems.append(f"row '{name}' ({part}): {key} is no flag of {COMMANDS}")
                                    continue
                            else:
                                alone = None
                            keys.add(key)
                            if column == "here, by default" and (values or alone is not None):
                                defaults[key] = alone if alone is not None else typed(key, values)
                scripts = {Path(s).name for s in re.findall(r"`([\w./-]+\.sh)`", row.get("in the recipes", ""))}
                rows.append(Row(part, name, row, keys, defaults, scripts))
    return rows, problems


# ---------------------------------------------------------------------------------------------------------------
# The checks


def recipe_scripts() -> list[Path]:
    return sorted(p for p in EXPERIMENTS.glob("*.sh") if p.name != "lib.sh")


def allowed(s: Setting) -> bool:
    return s.key in ALLOWED and (ALLOWED[s.key] is None or s.command in ALLOWED[s.key])


def check(rows: list[Row], settings: set[Setting], scripts: set[str]) -> list[str]:
    """Every disagreement between the rows and what the scripts set, one message each."""
    errors = []
    by_key = defaultdict(list)
    for row in rows:
        for key in row.keys:
            by_key[key].append(row)
    seen = set()                                 # one message for a form, however many command lines set it
    for s in sorted(settings, key=lambda s: (s.script, s.key, s.text)):
        if allowed(s) or (s.script, s.key, s.value) in seen:
            continue
        seen.add((s.script, s.key, s.value))
        if s.key not in by_key:
            default = code_default(s.key, s.command)
            if not same(s.value, default):
                errors.append(f"experiments/{s.script} sets `{s.text}` (the default is {show(default)}) and no row "
                              f"of docs/departures.md names {s.key}: an unlisted departure (add a row, or add {s.key} "
                              f"to ALLOWED in tests/test_departures.py if it changes nothing of the model or its "
                              f"training)")
            continue
        for row in by_key[s.key]:
            if not same(s.value, row.default(s.key, s.command)) and s.script not in row.scripts:
                errors.append(f"experiments/{s.script} sets `{s.text}`, not the default of the row '{row.name}' "
                              f"({row.part}), whose 'in the recipes' cell does not name {s.script}")
    for row in rows:
        for script in sorted(row.scripts):
            if script not in scripts:
                errors.append(f"the row '{row.name}' ({row.part}) names {script} in 'in the recipes': no such script "
                              f"in experiments/")
            elif not any(s.script == script and s.key in row.keys and not allowed(s)
                         and not same(s.value, row.default(s.key, s.command)) for s in settings):
                errors.append(f"the row '{row.name}' ({row.part}) names {script} in 'in the recipes', but "
                              f"experiments/{script} sets none of {', '.join(sorted(row.keys))} to another form "
                              f"than the default")
    return errors


@functools.cache
def page() -> tuple[list[Row], list[str]]:
    return read_tables(DOC.read_text())


@functools.cache
def recipes() -> tuple[set[Setting], list[str]]:
    settings, problems = set(), []
    for path in recipe_scripts():
        found, trouble = read_script(path)
        settings |= found
        problems += trouble
    return settings, problems


# ---------------------------------------------------------------------------------------------------------------
# The parser and the checker, on small texts with known answers


def _script(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


TABLE = """
## Perception

| where | the paper (released code) | here, by default | in the recipes | the paper's form | evidence |
|---|---|---|---|---|---|
| the depth cue (`ver_model/cva.py`) | none | `model.depth_cue=false` | `a.sh`: `model.depth_cue=true` | the default | — |

## Navigation

| where | the paper (released code) | here, by default | in the recipes | the paper's form | evidence |
|---|---|---|---|---|---|
| volume state | on | on | `a.sh`: `--no-volume-state` | the default | — |
| the progress cue | none | `--no-progress-cue` | none (`--progress-cue`) | the default | — |
| the fusion (Eq. 9) | as written | `--fusion masked` | none | `--fusion paper` | — |
"""


def test_overrides_are_read_inside_variables_and_through_loops(tmp_path):
    path = _script(tmp_path, "r.sh", 'RECIPE=${RECIPE:-model.depth_cue=true loss.enet_c=1.1}\n'
                                     'for up in trilinear none; do\n'
                                     '  python scripts/train_perception.py --config small $RECIPE model.upsample=$up\n'
                                     'done\n# model.colour_skip=true is a comment\n')
    settings, problems = read_script(path)
    found = {(s.key, s.value) for s in settings}
    assert {("model.depth_cue", True), ("loss.enet_c", 1.1), ("model.upsample", "trilinear"),
            ("model.upsample", "none"), ("--config", "small")} <= found
    assert not any(s.key == "model.colour_skip" for s in settings) and problems == []


def test_flags_are_read_through_shell_functions_and_their_arguments(tmp_path):
    path = _script(tmp_path, "n.sh", 'RUNS=${RUNS:-out/runs}\n'
                                     'train() {  # name, features, extra flags\n'
                                     '  $PY scripts/train_nav.py --data b --features $2 --out $RUNS/$1 \\\n'
                                     '      --tasks ${TASKS:-sap og} --steps 0 "${@:3}" > $RUNS/$1.log 2>&1\n'
                                     '}\n'
                                     'case $what in\n'
                                     '  oracle) train nav_oracle oracle ;;\n'
                                     '  no_state) train nav_no_state $RUNS/f --no-volume-state --no-progress-cue ;;\n'
                                     'esac\n')
    settings, problems = read_script(path)
    found = {(s.key, s.value) for s in settings}
    assert {("--features", "oracle"), ("--features", ANY), ("--no-volume-state", True), ("--progress-cue", False),
            ("--tasks", ("sap", "og")), ("--steps", 0), ("--out", ANY)} <= found
    assert problems == []


def test_the_functions_of_lib_sh_are_followed_where_a_script_sources_it(tmp_path):
    _script(tmp_path, "lib.sh", 'PY=${PY:-.venv/bin/python}\n'
                                'nav() {  # extra flags\n'
                                '  $PY -m ver_cli.train_nav --data b --out o "$@"\n'
                                '}\n')
    path = _script(tmp_path, "nav_x.sh", 'source "$(dirname "$0")/lib.sh"\nnav --fusion revisit --steps 0\n')
    settings, problems = read_script(path)
    assert {(s.key, s.value) for s in settings if s.key in ("--fusion", "--steps")} == {("--fusion", "revisit"),
                                                                                         ("--steps", 0)}
    assert problems == []


def test_a_command_substitution_of_a_function_takes_each_value_it_echoes(tmp_path):
    _script(tmp_path, "lib.sh", 'smoke() {  # the first argument in smoke mode, the second otherwise\n'
                                '  if [ "$SMOKE" = 1 ]; then echo "$1"; else echo "$2"; fi\n'
                                '}\n')
    path = _script(tmp_path, "p.sh", 'source "$(dirname "$0")/lib.sh"\n'
                                     'STEPS=${STEPS:-$(smoke 3 1056)}\n'
                                     'python -m ver_cli.render_dataset --data b --out o --width 96 $(smoke "--limit 2" "")\n'
                                     'python -m ver_cli.train_perception --out o model.heading_stride=$(smoke 1 2) '
                                     'train.steps=$STEPS --config $(date +%s)\n')
    settings, problems = read_script(path)
    found = {(s.key, s.value) for s in settings}
    assert {("--limit", 2), ("--width", 96), ("model.heading_stride", 1), ("model.heading_stride", 2),
            ("train.steps", 3), ("train.steps", 1056), ("--config", UNKNOWN)} <= found
    assert problems == []


def test_a_flag_no_command_has_is_a_problem_named_with_its_script(tmp_path):
    _, problems = read_script(_script(tmp_path, "t.sh", "python -m ver_cli.evaluate --zero-visuals\n"))
    assert problems == ["experiments/t.sh: --zero-visuals is no flag of evaluate"]


def test_the_table_gives_each_row_its_options_defaults_and_scripts():
    rows, problems = read_tables(TABLE)
    assert problems == []
    cue, state, progress, fusion = rows
    assert (cue.part, cue.name, cue.keys, cue.defaults, cue.scripts) == \
        ("Perception", "the depth cue", {"model.depth_cue"}, {"model.depth_cue": False}, {"a.sh"})
    assert (state.keys, state.defaults, state.default("--no-volume-state")) == ({"--no-volume-state"}, {}, False)
    assert (progress.keys, progress.defaults, progress.scripts) == \
        ({"--progress-cue"}, {"--progress-cue": False}, set())
    assert (fusion.keys, fusion.defaults) == ({"--fusion"}, {"--fusion": "masked"})


def test_the_checker_names_a_script_that_sets_a_form_its_row_does_not_name(tmp_path):
    a = _script(tmp_path, "a.sh", "python -m ver_cli.train_nav --no-volume-state\n"
                                  "python scripts/train_perception.py model.depth_cue=true\n")
    b = _script(tmp_path, "b.sh", "RECIPE=${RECIPE:-model.depth_cue=true}\n"
                                  "python scripts/train_perception.py $RECIPE\n"
                                  "python -m ver_cli.train_nav --fusion revisit --progress-cue\n")
    settings = read_script(a)[0] | read_script(b)[0]
    assert check(read_tables(TABLE)[0], settings, {"a.sh", "b.sh"}) == [
        "experiments/b.sh sets `--fusion revisit`, not the default of the row 'the fusion (Eq. 9)' (Navigation), "
        "whose 'in the recipes' cell does not name b.sh",
        "experiments/b.sh sets `--progress-cue`, not the default of the row 'the progress cue' (Navigation), whose "
        "'in the recipes' cell does not name b.sh",
        "experiments/b.sh sets `model.depth_cue=true`, not the default of the row 'the depth cue' (Perception), "
        "whose 'in the recipes' cell does not name b.sh"]


def test_the_checker_names_a_row_that_names_a_script_setting_only_the_default(tmp_path):
    a = _script(tmp_path, "a.sh", "python scripts/train_perception.py model.depth_cue=false\n")
    errors = check(read_tables(TABLE)[0], read_script(a)[0], {"a.sh"})
    assert errors == [
        "the row 'the depth cue' (Perception) names a.sh in 'in the recipes', but experiments/a.sh sets none of "
        "model.depth_cue to another form than the default",
        "the row 'volume state' (Navigation) names a.sh in 'in the recipes', but experiments/a.sh sets none of "
        "--no-volume-state to another form than the default"]


def test_the_checker_names_an_unlisted_departure_and_lets_allowed_options_pass(tmp_path):
    a = _script(tmp_path, "a.sh", "python -m ver_cli.train_nav --no-volume-state --seed 3 --threads 1 "
                                  "--neighbourhood 16\n"
                                  "python scripts/train_perception.py model.depth_cue=true model.colour_skip=true "
                                  "model.upsample=deconv train.steps=9 train.warmup=20\n")
    errors = check(read_tables(TABLE)[0], read_script(a)[0], {"a.sh"})
    assert [e.split(" (the default")[0] for e in errors] == [
        "experiments/a.sh sets `--neighbourhood 16`", "experiments/a.sh sets `model.colour_skip=true`"]
    assert "no row of docs/departures.md names model.colour_skip: an unlisted departure" in errors[1]


def test_a_path_in_a_script_matches_a_placeholder_default_and_not_a_concrete_one():
    assert same(typed("--features", ["out/features10/train"]), typed("--features", ["DIR"]))
    assert not same(typed("--features", ["oracle"]), typed("--features", ["DIR"]))
    assert not same(typed("--init", ["out/runs/a/checkpoint.pt"]), code_default("--init"))
    assert not same(UNKNOWN, UNKNOWN)


# ---------------------------------------------------------------------------------------------------------------
# The page against the recipes and the code


def test_the_page_has_a_table_of_the_six_columns_for_each_part():
    rows, problems = page()
    assert problems == []
    assert sorted({r.part for r in rows}, key=PARTS.index) == list(PARTS)
    empty = [f"{r.part}: '{r.name}' ({c})" for r in rows for c in COLUMNS if not r.cells.get(c)]
    assert empty == []


def test_every_recipe_script_is_read_and_names_only_flags_its_commands_have():
    settings, problems = recipes()
    assert problems == []
    assert {s.script for s in settings} == {p.name for p in recipe_scripts()}, "a recipe whose commands were not found"


def test_the_page_names_every_departure_of_the_recipes_and_only_those():
    settings, _ = recipes()
    errors = check(page()[0], settings, {p.name for p in recipe_scripts()})
    assert errors == [], "\n".join(errors)


def test_the_defaults_the_page_names_are_the_codes():
    """`model.`, `loss.`, `train.` keys against the `small` config; flags against their parser and the `small`
    preset (placeholders such as DIR are no default to compare)."""
    wrong = [f"{r.part}, '{r.name}': the page gives {key} = {show(value)}, the code {show(code_default(key))}"
             for r in page()[0] for key, value in r.defaults.items()
             if value is not ANY and not same(value, code_default(key))]
    assert wrong == [], "\n".join(wrong)


def test_every_config_key_the_page_names_exists():
    cfg = small_config()
    missing = [f"{r.part}, '{r.name}': {key}" for r in page()[0] for key in sorted(r.keys)
               if is_config_key(key) and not key.startswith("readout.")
               and not hasattr(getattr(cfg, key.split(".")[0]), key.split(".")[1])]
    assert missing == []

