"""The row scripts of experiments/: each states its figures and time, its figures are those of its results page,
and its whole chain runs in smoke mode (one chain in the default run, every one under -m slow)."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
ROWS = sorted(p for p in (REPO / "experiments").glob("*.sh") if p.name.startswith(("nav_", "perception_")))


def header(script: Path) -> list[str]:
    lines = []
    for line in script.read_text().splitlines()[1:]:
        if not line.startswith("#"):
            break
        lines.append(line[1:].strip())
    return lines


def expected(script: Path) -> tuple[Path, list[str]]:
    """The results page a script's header names, and the figures of its `Expected (...)` paragraph."""
    lines = header(script)
    start = next((i for i, line in enumerate(lines) if line.startswith("Expected (")), None)
    assert start is not None, f"{script.name}: no 'Expected (docs/results/PAGE.md): ...' line in its header"
    page = REPO / re.match(r"Expected \(([^)]+)\)", lines[start]).group(1)
    text = []
    for line in lines[start:]:
        if not line or line.startswith(("Time", "The row was made")):
            break
        text.append(line)
    return page, re.findall(r"(?<![\w.])\d+\.\d+(?!\d)", " ".join(text))


def test_there_is_a_row_script_for_each_kind_of_row():
    names = {p.stem for p in ROWS}
    assert {"nav_oracle_ver", "nav_learned_ver", "nav_vision_free", "nav_baselines", "perception_recipe",
            "perception_depth_colour"} <= names, names


@pytest.mark.parametrize("script", ROWS, ids=lambda p: p.name)
def test_a_row_script_states_its_figures_and_time_and_has_a_smoke_mode(script):
    text = script.read_text()
    subprocess.run(["bash", "-n", str(script)], check=True)
    assert 'source "$(dirname "$0")/lib.sh"' in text, f"{script.name}: does not use experiments/lib.sh"
    assert "$(smoke " in text, f"{script.name}: no smoke sizes ($(smoke SMALL FULL))"
    assert any(line.startswith("Time") for line in header(script)), f"{script.name}: no 'Time ...' line"
    assert any("SMOKE=1" in line for line in header(script)), f"{script.name}: its header shows no SMOKE=1 use"


@pytest.mark.parametrize("script", ROWS, ids=lambda p: p.name)
def test_a_row_scripts_figures_are_those_of_its_results_page(script):
    page, figures = expected(script)
    assert page.exists(), f"{script.name}: names {page.relative_to(REPO)}, which does not exist"
    assert figures, f"{script.name}: its Expected paragraph holds no figure"
    text = page.read_text()
    missing = [f for f in figures if not re.search(rf"(?<![\d.]){re.escape(f)}(?![\d])", text)]
    assert not missing, (f"{script.name}: expects {', '.join(missing)}, which {page.relative_to(REPO)} does not "
                         "show: make the header and the page agree")


def test_the_figure_reader_can_fail(tmp_path):
    script = tmp_path / "nav_x.sh"
    script.write_text("#!/usr/bin/env bash\n# A row.\n#\n# Expected (docs/results/navigation.md): SR 12.34 / SPL 0.5,\n"
                      "# zeroed 7.25.\n# Time: a minute.\n")
    page, figures = expected(script)
    assert page == REPO / "docs/results/navigation.md" and figures == ["12.34", "0.5", "7.25"]


def smoke(script: str, tmp_path: Path) -> dict:
    """Run a row script in smoke mode with every output under tmp_path; its last metrics file."""
    env = dict(os.environ, SMOKE="1", PY=sys.executable, BENCH=str(tmp_path / "bench"), DATA=str(tmp_path / "data"),
               OUT=str(tmp_path / script))
    run = subprocess.run(["bash", str(REPO / "experiments" / f"{script}.sh")], env=env, capture_output=True,
                         text=True, timeout=1200)
    assert run.returncode == 0, f"{script}.sh failed:\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}"
    assert "] done:" in run.stdout, run.stdout[-2000:]
    return {p.name: p for p in (tmp_path / script).rglob("*.json")
            if p.name.endswith("metrics.json") or p.name == "depth_colour.json"}


def test_the_oracle_navigation_row_runs_from_nothing_in_smoke_mode(tmp_path):
    found = smoke("nav_oracle_ver", tmp_path)
    assert {"ver_oracle_metrics.json", "ver_oracle_zero_visual_metrics.json"} <= set(found), found
    summary = json.loads(found["ver_oracle_metrics.json"].read_text())["summary"]
    assert summary["episodes"] > 0 and 0 <= summary["sr"] <= 100, summary


@pytest.mark.slow
@pytest.mark.parametrize("script", [p.stem for p in ROWS if p.stem != "nav_oracle_ver"])
def test_every_row_script_runs_from_nothing_in_smoke_mode(script, tmp_path):
    assert smoke(script, tmp_path), f"{script}.sh wrote no metrics"


@pytest.mark.slow
def test_the_views_comparison_runs_from_nothing_in_smoke_mode(tmp_path):
    """experiments/compare_views.sh: the learned-VER chain, the two views caches, a views agent on each, scored."""
    env = dict(os.environ, SMOKE="1", PY=sys.executable, BENCH=str(tmp_path / "bench"), DATA=str(tmp_path / "data"),
               OUT=str(tmp_path / "cv"), VER_OUT=str(tmp_path / "ver"))
    run = subprocess.run(["bash", str(REPO / "experiments" / "compare_views.sh")], env=env, capture_output=True,
                         text=True, timeout=1800)
    assert run.returncode == 0, f"compare_views.sh failed:\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}"
    for arm in ("views", "views_oracle"):
        summary = json.loads((tmp_path / "cv" / f"{arm}_s0" / "eval" / f"{arm}_metrics.json").read_text())["summary"]
        assert summary["episodes"] > 0 and 0 <= summary["sr"] <= 100, (arm, summary)
