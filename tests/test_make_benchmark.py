"""scripts/make_benchmark.py --extra-train-houses: more training houses against the same evaluation."""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_extra_train_houses_keep_the_evaluation(benchmark_dir, tmp_path):
    sys.path.insert(0, str(REPO / "scripts"))
    import make_benchmark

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


def test_extra_train_houses_refuse_a_negative_count(tmp_path):
    sys.path.insert(0, str(REPO / "scripts"))
    import make_benchmark

    with pytest.raises(SystemExit, match="extra-train-houses"):
        make_benchmark.main(["--out", str(tmp_path / "b"), "--extra-train-houses", "-1"])
