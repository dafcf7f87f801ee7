"""Per-viewpoint label time: our cached scene grid against voxelizing the mesh afresh with trimesh.

    python benchmarks/bench_labels.py [--houses 2] [--viewpoints 10]

Ours: LabelMaker.viewpoint = occupancy at the 4 VER levels and 120x120x35, boxes and layout, from
the scan grid built once (its build time is reported apart). Afresh: the mesh cropped to the
viewpoint's 12 x 12 x 3.5 m volume and voxelized by trimesh at 0.1 m (surface voxels only, no
classes: less work than ours). Both run in the same process on the same viewpoints, interleaved.
"""
from __future__ import annotations

import argparse
import platform
import tempfile
import time

import numpy as np
import trimesh

from ver_sim.labels import LabelMaker
from ver_sim.scene.procedural import generate_house, write_house_files
from ver_sim.scene.scan import Scan


def afresh(scan: Scan, centre: np.ndarray) -> int:
    v, f = scan.mesh.vertices, scan.mesh.faces
    lo, hi = centre + [-6, -6, -1.5], centre + [6, 6, 2.0]
    tri = v[f]
    keep = np.all((tri.max(1) >= lo) & (tri.min(1) <= hi), axis=1)
    mesh = trimesh.Trimesh(v, f[keep], process=False)
    vox = mesh.voxelized(pitch=0.1)
    return int(vox.filled_count)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--houses", type=int, default=2)
    ap.add_argument("--viewpoints", type=int, default=10)
    args = ap.parse_args(argv)
    root = tempfile.mkdtemp()
    ours_t, fresh_t, build_t = [], [], []
    for i in range(args.houses):
        h = generate_house(0, i)
        write_house_files(h, root)
        scan = Scan.load(root, h.scan)
        t = time.perf_counter()
        lm = LabelMaker(scan)
        build_t.append(time.perf_counter() - t)
        vids = scan.graph.viewpoints[: args.viewpoints]
        lm.viewpoint(vids[0]), afresh(scan, scan.viewpoint_position(vids[0]))          # warm up
        for vid in vids:
            c = scan.viewpoint_position(vid)
            t = time.perf_counter()
            lm.viewpoint(vid)
            ours_t.append(time.perf_counter() - t)
            t = time.perf_counter()
            afresh(scan, c)
            fresh_t.append(time.perf_counter() - t)
    ours, fresh = np.median(ours_t), np.median(fresh_t)
    print(f"machine: {platform.machine()} {platform.processor() or ''}, {__import__('os').cpu_count()} cores")
    print(f"scene grid build (once per scan, 0.05 m): median {np.median(build_t):.2f} s")
    print(f"ours, all levels + boxes + layout, per viewpoint: median {ours * 1000:.1f} ms over {len(ours_t)} viewpoints")
    print(f"trimesh voxelize afresh at 0.1 m, per viewpoint:  median {fresh * 1000:.1f} ms")
    print(f"ratio afresh / ours: {fresh / ours:.1f}x")


if __name__ == "__main__":
    main()
