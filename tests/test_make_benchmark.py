"""scripts/make_benchmark.py --extra-train-houses: more training houses against the same evaluation."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_extra_train_houses_keep_the_evaluation(benchmark_dir, tmp_path):
    from ver_cli import make_benchmark

    out = tmp_path / "bench_x"
    shutil.copytree(benchmark_dir / "cache", out / "cache", ignore=shutil.ignore_patterns("oracle*"))  # grids: speed
    make_benchmark.main(["--out", str(out), "--seed", "3", "--train-houses", "2", "--val-unseen-houses", "1",
                         "--test-houses", "1", "--paths-per-house", "6", "--extra-train-houses", "1"])
    base = json.loads((benchmark_dir / "splits.json").read_text())
    more = json.loads((out / "splits.json").read_text())
    assert more["val_unseen"] == base["val_unseen"] and more["test"] == base["test"]
    assert more["train"][:2] == base["train"] and len(more["train"]) == 3
    assert more["train"][2] not in base["train"] + base["val_unseen"] + base["test"]
    for split in ("val_unseen", "test"):
        for name in (f"R2R/R2R_{split}.json", f"REVERIE/REVERIE_{split}.json", f"R4R/R4R_{split}.json"):
            assert (out / name).read_bytes() == (benchmark_dir / name).read_bytes(), name
    train = json.loads((out / "R2R" / "R2R_train.json").read_text())
    base_train = json.loads((benchmark_dir / "R2R" / "R2R_train.json").read_text())
    assert train[: len(base_train)] == base_train
    assert {r["scan"] for r in train[len(base_train):]} == {more["train"][2]}


def test_extra_train_houses_refuse_a_negative_count(tmp_path, capsys):
    from ver_cli import make_benchmark

    with pytest.raises(SystemExit) as e:                  # argparse's one line, exit code 2
        make_benchmark.main(["--out", str(tmp_path / "b"), "--extra-train-houses", "-1"])
    assert e.value.code == 2 and "argument --extra-train-houses: must be 0 or more" in capsys.readouterr().err


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_workers_build_the_same_files(benchmark_dir, tmp_path):
    """--workers 2 builds the houses in two processes (their files, label grids and boxes) and writes every file
    the one-process build of the session's tiny benchmark wrote, byte for byte: the grids too, computed afresh."""
    from ver_cli import make_benchmark

    out = tmp_path / "bench_w"
    make_benchmark.main(["--out", str(out), "--seed", "3", "--train-houses", "2", "--val-unseen-houses", "1",
                         "--test-houses", "1", "--paths-per-house", "6", "--workers", "2"])
    mine, base = _files(out), _files(benchmark_dir)      # other tests may add caches to benchmark_dir, not files
    assert sorted(k for k in mine if not k.startswith("cache/")) == sorted(k for k in base if not k.startswith("cache/"))
    assert len([k for k in mine if k.startswith("cache/")]) == 4          # the four houses' label grids
    assert [k for k in mine if k not in base or mine[k] != base[k]] == []


def test_workers_refuse_zero(tmp_path, capsys):
    from ver_cli import make_benchmark

    with pytest.raises(SystemExit) as e:
        make_benchmark.main(["--out", str(tmp_path / "b"), "--workers", "0"])
    assert e.value.code == 2 and "argument --workers: must be 1 or more" in capsys.readouterr().err


def test_r4r_join_equals_every_ordered_pair(benchmark_dir):
    """r4r_records groups the records by scan; its output is that of the all-pairs join written out here
    (google-research's r4r_generate_data.py: every ordered pair of one scan within 3 m), in the same order."""
    from ver_sim.episodes.generate import r4r_records
    from ver_sim.scene.scan import Scan

    r2r = [r for s in ("train", "val_unseen") for r in json.loads((benchmark_dir / "R2R" / f"R2R_{s}.json").read_text())]
    graphs = {s: Scan.load(benchmark_dir, s).graph for s in {r["scan"] for r in r2r}}
    pairs = [(a["path_id"], b["path_id"]) for a in r2r for b in r2r if a is not b and a["scan"] == b["scan"]
             and graphs[a["scan"]].distance(a["path"][-1], b["path"][0]) <= 3.0]
    got = r4r_records(r2r, graphs)
    assert len(pairs) > 10 and len({r["scan"] for r in r2r}) == 3
    assert [(r["first_path_id"], r["second_path_id"]) for r in got] == pairs
    for rec in got:
        assert rec["path"][0] == next(r for r in r2r if r["path_id"] == rec["first_path_id"])["path"][0]
        assert rec["path"][-1] == next(r for r in r2r if r["path_id"] == rec["second_path_id"])["path"][-1]
