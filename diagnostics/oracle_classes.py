"""What the one-hot oracle VER keeps of each class: the majority rule against the class shares.

    python diagnostics/oracle_classes.py --data out/nav40p --split train --last 4

Over every viewpoint of the chosen houses, on the agent's grid (4 x 15 x 15 cells of 0.8 m over the VER range),
per class: the cells holding it in any sub-sample (share > 0: the oracle_share features), the cells whose
majority class it is (the one-hot oracle), their ratio, and the median share of the occupied sub-samples it fills
where it is present. Prints a markdown table.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def main(argv=None) -> None:
    from ver_sim.categories import CLASS_NAMES, NUM_CLASSES
    from ver_sim.geometry import GridSpec
    from ver_sim.labels import LabelMaker
    from ver_sim.scene.scan import Scan

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="benchmark root (splits.json, v1/scans)")
    ap.add_argument("--split", default="train")
    ap.add_argument("--last", type=int, default=4, help="the split's last N houses (the sweep's held-out four)")
    ap.add_argument("--shape", type=int, nargs=3, default=[4, 15, 15], metavar=("Z", "Y", "X"))
    args = ap.parse_args(argv)
    splits = Path(args.data) / "splits.json"
    if not splits.exists():
        sys.exit(f"{splits}: not found; give --data a benchmark made by scripts/make_benchmark.py")
    scans = json.loads(splits.read_text())[args.split][-args.last:]
    spec = GridSpec(shape=tuple(args.shape))
    present, major = np.zeros(NUM_CLASSES, int), np.zeros(NUM_CLASSES, int)
    of_occupied: list[list[np.ndarray]] = [[] for _ in range(NUM_CLASSES)]
    views = 0
    for scan_id in scans:
        scan = Scan.load(args.data, scan_id)
        lm = LabelMaker(scan, cache_dir=Path(args.data) / "cache")
        for vid in scan.graph.viewpoints:
            pos = scan.viewpoint_position(vid)
            occ = lm.occupancy(pos, spec).reshape(-1)
            shares = lm.class_shares(pos, spec).reshape(NUM_CLASSES, -1)
            filled = 1.0 - shares[0]
            for k in range(1, NUM_CLASSES):
                m = shares[k] > 0
                present[k] += int(m.sum())
                major[k] += int((occ == k).sum())
                of_occupied[k].append(shares[k][m] / np.maximum(filled[m], 1e-9))
            views += 1
    print(f"{len(scans)} houses of {args.split} ({', '.join(scans)}), {views} viewpoints, grid {tuple(args.shape)}\n")
    print("| class | cells holding it | cells it is the majority of | kept by one-hot | median share of the occupied |")
    print("|---|---|---|---|---|")
    for k in range(1, NUM_CLASSES):
        med = float(np.median(np.concatenate(of_occupied[k]))) if present[k] else 0.0
        print(f"| {CLASS_NAMES[k]} | {present[k]} | {major[k]} | {major[k] / max(present[k], 1):.2f} | {med:.2f} |")


if __name__ == "__main__":
    main()
