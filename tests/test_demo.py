"""make demo's side-by-side training of its two navigation agents (scripts/demo.py train_side_by_side)."""
from __future__ import annotations

import argparse
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _args(steps: int) -> argparse.Namespace:
    return argparse.Namespace(pretrain_steps=steps, nav_minutes=5.0, dagger_steps=0, device="cpu")


def test_side_by_side_trains_every_agent(benchmark_dir, oracle_train, tmp_path, capsys):
    from ver_cli.demo import train_side_by_side

    runs = {"a": (tmp_path / "a", "oracle"), "b": (tmp_path / "b", "oracle")}
    train_side_by_side(runs, benchmark_dir, _args(2))
    for name, (ndir, _) in runs.items():
        assert (ndir / "checkpoint.pt").is_file(), name
        assert "agent config" in (ndir / "train_log.txt").read_text()
    said = capsys.readouterr().out
    assert "a done" in said and "b done" in said


def test_side_by_side_failure_names_the_run_and_keeps_the_other(benchmark_dir, oracle_train, tmp_path):
    from ver_cli.demo import train_side_by_side

    runs = {"good": (tmp_path / "good", "oracle"), "bad": (tmp_path / "bad", str(tmp_path / "no_features"))}
    with pytest.raises(SystemExit) as e:
        train_side_by_side(runs, benchmark_dir, _args(1))
    msg = str(e.value)
    assert "bad (exit" in msg and "no_features" in msg and "good (exit" not in msg
    assert (tmp_path / "good" / "checkpoint.pt").is_file()      # the run that worked is kept
    assert not (tmp_path / "bad" / "checkpoint.pt").exists()
