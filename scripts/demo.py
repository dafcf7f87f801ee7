"""The main job on the embedded default (procedural houses), as far as the pipeline exists.

    python scripts/demo.py --out out/demo

1. generates a few procedural houses in the Matterport3D layout (reused when already there);
2. renders the simulator's 36-view panorama at one viewpoint and writes it as a PNG;
3. writes a top-down map of the house with its navigation graph, and label slices at that viewpoint.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from PIL import Image

from ver_sim.labels import LabelMaker
from ver_sim.render import CameraRig, Renderer, panorama
from ver_sim.scene.connectivity import connectivity_path
from ver_sim.scene.procedural import generate_house, update_scans_txt, write_house_files
from ver_sim.scene.scan import Scan
from ver_sim.viz import occupancy_slices, topdown_map


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/demo")
    ap.add_argument("--houses", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", type=int, default=224, help="view width and height (pixels)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    scenes = out / "scenes"
    t0 = time.time()
    scans = []
    for i in range(args.houses):
        h = generate_house(args.seed, i)
        if not connectivity_path(scenes, h.scan).exists():
            write_house_files(h, scenes)
        scans.append(h.scan)
    update_scans_txt(scenes, scans)
    print(f"[demo] {len(scans)} houses in {scenes} ({time.time() - t0:.1f} s)")

    scan = Scan.load(scenes, scans[0])
    vps = scan.graph.viewpoints
    vid = max(vps, key=lambda v: scan.graph.graph.degree[v])       # a well-connected viewpoint
    rig = CameraRig(width=args.size, height=args.size)
    t = time.time()
    renderer = Renderer(scan, rig)
    views = renderer.render(vid)
    pano = out / f"{scan.id}_{vid[:8]}_panorama.png"
    Image.fromarray(panorama(views["rgb"], rig)).save(pano)
    depth = views["depth"]
    dimg = (np.clip(depth / 8.0, 0, 1) * 255).astype(np.uint8)[..., None].repeat(3, -1)
    Image.fromarray(panorama(dimg, rig)).save(out / f"{scan.id}_{vid[:8]}_depth.png")
    print(f"[demo] rendered {rig.n_views} views at {rig.width}x{rig.height} in {time.time() - t:.1f} s -> {pano}")

    t = time.time()
    labels = LabelMaker(scan, cache_dir=out / "cache")
    lab = labels.viewpoint(vid)
    top = out / f"{scan.id}_topdown.png"
    topdown_map(scan, labels.grid, paths=[([vid], (220, 30, 30))]).save(top)
    occupancy_slices(lab.occupancy["32x120x120"]).save(out / f"{scan.id}_{vid[:8]}_occupancy.png")
    summary = {
        "scan": scan.id, "viewpoint": vid, "viewpoints": len(vps), "edges": scan.graph.graph.number_of_edges(),
        "objects": len(scan.objects), "boxes_at_viewpoint": int(len(lab.boxes)), "region": lab.region,
        "files": sorted(p.name for p in out.glob("*.png")),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"[demo] labels and top-down map in {time.time() - t:.1f} s -> {top}")
    print(f"[demo] done in {time.time() - t0:.1f} s: everything is in {out}/")


if __name__ == "__main__":
    main()
