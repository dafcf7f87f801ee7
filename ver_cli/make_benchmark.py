"""A procedural VLN benchmark in the real layout: houses, R2R / REVERIE / R4R episodes, splits.

    python scripts/make_benchmark.py --out DIR --seed S --train-houses N --val-unseen-houses M --test-houses K [--workers W]
        [--shape mp3d]

writes DIR/v1/scans/..., DIR/connectivity/... (houses), DIR/R2R/R2R_<split>.json,
DIR/REVERIE/REVERIE_<split>.json with DIR/REVERIE/BBoxes.json, DIR/R4R/R4R_<split>.json,
DIR/R2R/vocab.txt (the words of the train instructions) and DIR/splits.json.
Splits: train and val_seen on the train houses (different paths), val_unseen and test on houses of
their own. The same arguments give the same files. --extra-train-houses N adds N more training houses
after the test houses (house indices train + val_unseen + test onwards), so the val_unseen and test
houses and episodes stay those of the same command without it (a larger training set against the same
evaluation; the vocabulary may grow).
--workers W builds the houses (files, label grids, REVERIE boxes) in W processes; the episodes are then drawn
in house order in this process, so every file is the same for any W.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ver_sim import cli as arg
from ver_sim.episodes.generate import object_bboxes, r2r_records, r4r_records, reverie_records, sample_paths
from ver_sim.episodes.instructions import Vocab
from ver_sim.io import atomic_write_json
from ver_sim.labels import LabelMaker
from ver_sim.outputs import add_overwrite_flag, claim, command
from ver_sim.progress import progress
from ver_sim.scene.procedural import update_scans_txt, write_house_files
from ver_sim.scene.shapes import SHAPES, generate
from ver_sim.scene.scan import Scan


@command
def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    add_overwrite_flag(ap)
    ap.add_argument("--seed", type=arg.seed, default=0)
    ap.add_argument("--train-houses", type=arg.int_range(1, hint="the vocabulary is the training instructions' words"),
                    default=8)
    ap.add_argument("--val-unseen-houses", type=arg.non_negative_int, default=2, help="0: an empty val_unseen split")
    ap.add_argument("--test-houses", type=arg.non_negative_int, default=2, help="0: an empty test split")
    ap.add_argument("--paths-per-house", type=arg.positive_int, default=12,
                    help="R2R paths per train house (val and test: half, at least 2)")
    ap.add_argument("--extra-train-houses", type=arg.non_negative_int, default=0,
                    help="training houses added after the test houses (val_unseen and test unchanged)")
    ap.add_argument("--workers", type=arg.positive_int, default=1,
                    help="processes that build the houses (their files, label grids and boxes); the same files for any count")
    ap.add_argument("--shape", choices=SHAPES, default="small",
                    help="small: one floor of 3-8 rooms (the benchmarks of the results); mp3d: one to three storeys "
                         "joined by stairs, 8-40 rooms, about a hundred viewpoints (ver_sim/scene/storeys.py)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    counts = {"train": args.train_houses, "val_unseen": args.val_unseen_houses, "test": args.test_houses}
    house_split, index = {}, 0
    for split in ("train", "val_unseen", "test"):
        for _ in range(counts[split]):
            house_split[index] = split
            index += 1
    for _ in range(args.extra_train_houses):     # after the test houses: the evaluation houses do not move
        house_split[index] = "train"
        index += 1
    splits: dict[str, list[str]] = {"train": [], "val_seen": [], "val_unseen": [], "test": []}
    r2r: dict[str, list[dict]] = {k: [] for k in splits}
    reverie: dict[str, list[dict]] = {k: [] for k in splits}
    bboxes: dict[str, dict] = {}
    graphs = {}
    next_id = {"r2r": 0}
    claim(out, "benchmark", args.overwrite)
    houses = _build_houses(args.seed, index, out, args.workers, args.shape)
    for i, (scan_id, house_bboxes) in enumerate(progress(houses, total=index, desc="benchmark houses", unit="house")):
        scan = Scan.load(out, scan_id)
        graphs[scan.id] = scan.graph
        grid = LabelMaker(scan, cache_dir=out / "cache").grid      # written by _build_house: read from the cache
        rng = np.random.default_rng([args.seed, i, 7])
        bboxes.update(house_bboxes)
        split = house_split[i]
        if split == "train":
            paths = sample_paths(scan, rng, args.paths_per_house + args.paths_per_house // 3)
            groups = {"train": paths[: args.paths_per_house], "val_seen": paths[args.paths_per_house:]}
            splits["train"].append(scan.id)
            splits["val_seen"].append(scan.id)
        else:
            groups = {split: sample_paths(scan, rng, max(2, args.paths_per_house // 2))}
            splits[split].append(scan.id)
        for s, paths in groups.items():
            recs = r2r_records(scan, grid, rng, paths, next_id["r2r"])
            r2r[s] += recs
            reverie[s] += reverie_records(scan, grid, rng, paths, bboxes, next_id["r2r"])
            next_id["r2r"] += len(paths)
    update_scans_txt(out, [s for v in splits.values() for s in v])
    summary = {}
    for s in splits:
        atomic_write_json(out / "R2R" / f"R2R_{s}.json", r2r[s], indent=None)
        atomic_write_json(out / "REVERIE" / f"REVERIE_{s}.json", reverie[s], indent=None)
        r4r = r4r_records(r2r[s], graphs)
        atomic_write_json(out / "R4R" / f"R4R_{s}.json", r4r, indent=None)
        summary[s] = {"scans": len(splits[s]), "r2r_paths": len(r2r[s]), "reverie_items": len(reverie[s]), "r4r_paths": len(r4r)}
    atomic_write_json(out / "REVERIE" / "BBoxes.json", bboxes)
    Vocab.build(t for r in r2r["train"] + reverie["train"] for t in r["instructions"]).save(out / "R2R" / "vocab.txt")
    atomic_write_json(out / "splits.json", splits, indent=1)
    print(json.dumps(summary, indent=1))
    print(f"wrote the benchmark to {out}")
    return summary


def _build_house(seed: int, i: int, out: Path, shape: str = "small") -> tuple[str, dict]:
    """House i's files and label grid (into out/cache), and the REVERIE boxes of its viewpoints: the part of a
    house that depends on no other house, so that workers can build houses side by side."""
    h = generate(seed, i, shape)
    write_house_files(h, out)
    scan = Scan.load(out, h.scan)
    grid = LabelMaker(scan, cache_dir=out / "cache").grid
    return scan.id, {f"{scan.id}_{vid}": object_bboxes(scan, grid, vid) for vid in scan.graph.viewpoints}


def _build_houses(seed: int, count: int, out: Path, workers: int, shape: str = "small"):
    """_build_house for houses 0..count-1, yielded in house order (with `workers` processes where above 1)."""
    if workers == 1:
        yield from (_build_house(seed, i, out, shape) for i in range(count))
        return
    import multiprocessing
    from functools import partial

    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        yield from pool.imap(partial(_build_house, seed, out=out, shape=shape), range(count), chunksize=4)


def cli() -> None:
    """The console command `ver-make-benchmark`: main() with input errors as one line and exit code 2."""
    from ver_sim.cli import run

    run(main)


if __name__ == "__main__":
    cli()
