"""The main job on the embedded default (procedural houses), as far as the pipeline exists.

    python scripts/demo.py --out out/demo

1. a small procedural benchmark: houses in the Matterport3D layout with R2R, REVERIE and R4R
   episodes (train / val_seen / val_unseen / test);
2. the 36-view panorama (RGB and depth) at one viewpoint, a top-down map of the house with its
   navigation graph and a few reference paths, and occupancy slices at that viewpoint, as PNGs;
3. the val_unseen dataset rendered to HDF5 (the first viewpoints of each scan);
4. closed-loop evaluation of the random and shortest-path agents on val_unseen, printed as a table.
Re-running reuses what is already done.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent))

import evaluate  # noqa: E402
import make_benchmark  # noqa: E402
import render_dataset  # noqa: E402

from ver_sim.labels import LabelMaker  # noqa: E402
from ver_sim.render import CameraRig, Renderer, panorama  # noqa: E402
from ver_sim.scene.scan import Scan  # noqa: E402
from ver_sim.viz import occupancy_slices, topdown_map  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/demo")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", type=int, default=224, help="view width and height (pixels)")
    ap.add_argument("--dataset-viewpoints", type=int, default=4, help="viewpoints per scan rendered to HDF5")
    args = ap.parse_args(argv)
    out = Path(args.out)
    bench = out / "benchmark"
    t0 = time.time()

    if not (bench / "splits.json").exists():
        print("[demo] 1/4 generating the procedural benchmark")
        make_benchmark.main(["--out", str(bench), "--seed", str(args.seed), "--train-houses", "4",
                             "--val-unseen-houses", "2", "--test-houses", "1", "--paths-per-house", "8"])
    else:
        print(f"[demo] 1/4 benchmark already in {bench}")
    splits = json.loads((bench / "splits.json").read_text())

    print("[demo] 2/4 panorama, top-down map and labels")
    scan = Scan.load(bench, splits["val_unseen"][0])
    vid = max(scan.graph.viewpoints, key=lambda v: scan.graph.graph.degree[v])
    rig = CameraRig(width=args.size, height=args.size)
    renderer = Renderer(scan, rig)
    views = renderer.render(vid)
    renderer.close()
    Image.fromarray(panorama(views["rgb"], rig)).save(out / "panorama.png")
    depth = (np.clip(views["depth"] / 8.0, 0, 1) * 255).astype(np.uint8)[..., None].repeat(3, -1)
    Image.fromarray(panorama(depth, rig)).save(out / "panorama_depth.png")
    labels = LabelMaker(scan, cache_dir=bench / "cache")
    lab = labels.viewpoint(vid)
    eps = json.loads((bench / "R2R" / "R2R_val_unseen.json").read_text())
    colours = [(220, 30, 30), (30, 120, 220), (30, 170, 60)]
    paths = [(e["path"], colours[k % 3]) for k, e in enumerate([e for e in eps if e["scan"] == scan.id][:3])]
    topdown_map(scan, labels.grid, paths=paths).save(out / "topdown.png")
    occupancy_slices(lab.occupancy["32x120x120"]).save(out / "occupancy_slices.png")

    print("[demo] 3/4 rendering the val_unseen dataset")
    render_dataset.main(["--data", str(bench), "--split", "val_unseen", "--out", str(out / "dataset"),
                         "--limit", str(args.dataset_viewpoints), "--width", str(args.size), "--height", str(args.size)])

    print("[demo] 4/4 closed-loop evaluation on val_unseen")
    evaluate.main(["--data", str(bench), "--dataset", "r2r", "--split", "val_unseen",
                   "--agent", "random", "shortest", "--out", str(out / "eval")])
    print(f"[demo] done in {time.time() - t0:.0f} s. Pictures: {out}/panorama.png, topdown.png, occupancy_slices.png; "
          f"benchmark: {bench}; dataset: {out}/dataset; metrics: {out}/eval/metrics.md")


if __name__ == "__main__":
    main()
