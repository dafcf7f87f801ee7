"""Views/s of our renderer (36-view rig, 224x224) against a bare SAPIEN loop over the same scene and camera.

    python benchmarks/bench_render.py [--viewpoints 4] [--size 224]

Bare loop: set the camera pose, update_render, take_picture, and download Color, Position and
Segmentation, nothing else. Ours: Renderer.render (the same, plus depth, instance and class maps
and the camera matrices). Textured: Renderer(mesh="textured"), the colour of the textured OBJ drawn in a
second scene beside the segmentation one. Interleaved per viewpoint, after a warm-up, in one process.
"""
from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from ver_sim import geometry
from ver_sim.render import CameraRig, Renderer, _sapien_pose
from ver_sim.scene.procedural import generate_house, write_house_files
from ver_sim.scene.scan import Scan


def bare(r: Renderer, pos: np.ndarray) -> None:
    heads, elevs = r.rig.angles()
    for h, e in zip(heads, elevs):
        r.camera.entity.set_pose(_sapien_pose(geometry.cam2world_cv(pos, h, e)))
        r.scene.update_render()
        r.camera.take_picture()
        for name in ("Color", "Position", "Segmentation"):
            r.camera.get_picture(name)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--viewpoints", type=int, default=4)
    ap.add_argument("--size", type=int, default=224)
    args = ap.parse_args(argv)
    root = tempfile.mkdtemp()
    h = generate_house(0, 0)
    write_house_files(h, root)
    scan = Scan.load(root, h.scan)
    rig = CameraRig(width=args.size, height=args.size)
    r = Renderer(scan, rig)
    tex = Renderer(scan, rig, mesh="textured")
    vids = scan.graph.viewpoints[: args.viewpoints]
    r.render(vids[0]), bare(r, scan.viewpoint_position(vids[0])), tex.render(vids[0])   # warm-up (shader compile)
    t_ours, t_bare, t_tex = 0.0, 0.0, 0.0
    for vid in vids:
        t = time.perf_counter()
        r.render(vid)
        t_ours += time.perf_counter() - t
        t = time.perf_counter()
        bare(r, scan.viewpoint_position(vid))
        t_bare += time.perf_counter() - t
        t = time.perf_counter()
        tex.render(vid)
        t_tex += time.perf_counter() - t
    n = len(vids) * r.rig.n_views
    print(f"{n} views at {args.size}x{args.size}: ours {n / t_ours:.1f} views/s, bare SAPIEN {n / t_bare:.1f} views/s, "
          f"overhead {100 * (t_ours / t_bare - 1):.1f}%; textured {n / t_tex:.1f} views/s "
          f"({t_tex / t_ours:.2f}x the time of the segmentation render)")


if __name__ == "__main__":
    main()
