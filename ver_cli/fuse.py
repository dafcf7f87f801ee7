"""Fuse the rendered RGB-D views of a viewpoint, or of a whole scan, into a mesh (open3d's TSDF), and check it
against the scene mesh.

    python scripts/fuse.py --data DIR --scan SCAN [--viewpoint VP ...] --out mesh.ply [--voxel 0.02] [--check]

Every viewpoint of the scan unless --viewpoint names some; the rig as render_dataset.py's (default 36 views,
here 128x128). --check prints the Chamfer distances both ways between the fused surface and the part of the
scene mesh the views see within 4 m: an independent check of the depth and camera conventions (they agree to within
two voxels when all is right; ver_sim/fusion.py).
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from ver_sim import cli as arg
from ver_sim.io import atomic_write_bytes
from ver_sim.outputs import add_overwrite_flag, check_file, command
from ver_sim.scene.errors import InputError


@command
def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="benchmark or Matterport3D root (v1/scans, connectivity)")
    ap.add_argument("--scan", required=True)
    ap.add_argument("--viewpoint", action="append", help="a viewpoint id (repeatable; default: every viewpoint)")
    ap.add_argument("--out", required=True, help="the fused mesh, .ply")
    add_overwrite_flag(ap)
    ap.add_argument("--voxel", type=arg.positive_float, default=0.02, help="TSDF voxel size, metres")
    ap.add_argument("--max-depth", type=arg.positive_float, default=10.0, help="metres: farther depth is not fused")
    ap.add_argument("--headings", type=arg.headings, default=12)
    ap.add_argument("--elevations", type=arg.elevations, default=(-30.0, 0.0, 30.0),
                    help="degrees, ascending, comma-separated, each strictly between -90 and 90")
    ap.add_argument("--width", type=arg.image_size, default=128)
    ap.add_argument("--height", type=arg.image_size, default=128)
    ap.add_argument("--check", action="store_true", help="Chamfer distances to the scene mesh the views see")
    args = ap.parse_args(argv)
    import trimesh

    from ver_sim import fusion
    from ver_sim.render import CameraRig, Renderer
    from ver_sim.scene.scan import Scan

    if not args.out.endswith(".ply"):
        raise InputError(f"--out {args.out}: the fused mesh is written as PLY; name it <something>.ply")
    check_file(args.out, "fused mesh", args.overwrite)
    scan = Scan.load(args.data, args.scan)
    vids = args.viewpoint or scan.graph.viewpoints
    for v in vids:
        if v not in scan.graph:
            raise InputError(f"--viewpoint {v}: not a viewpoint of scan {args.scan} (see its connectivity file)")
    renderer = Renderer(scan, CameraRig(args.headings, args.elevations, args.width, args.height))
    t = time.perf_counter()
    views = [renderer.render(v) for v in vids]
    t_render = time.perf_counter() - t
    t = time.perf_counter()
    mesh = fusion.fuse_tsdf(views, voxel=args.voxel, max_depth=args.max_depth)
    t_fuse = time.perf_counter() - t
    renderer.close()
    if not len(mesh["faces"]):
        raise InputError(f"scan {args.scan}: the views fused into no surface (all depth beyond --max-depth?)")
    ply = trimesh.Trimesh(mesh["vertices"], mesh["faces"], vertex_colors=mesh["colors"], process=False).export(file_type="ply")
    atomic_write_bytes(args.out, ply)
    out = {"scan": args.scan, "viewpoints": len(vids), "views": sum(len(v["depth"]) for v in views),
           "vertices": len(mesh["vertices"]), "faces": len(mesh["faces"]), "voxel": args.voxel,
           "render_s": round(t_render, 2), "fuse_s": round(t_fuse, 2), "out": args.out}
    if args.check:
        out.update(check(scan, views, mesh, args.voxel))
    print(json.dumps(out, indent=1))
    return out


CHECK_DEPTH = 4.0     # metres: beyond it a 128-pixel view's rays are more than 3.5 cm apart


def check(scan, views, mesh: dict, voxel: float) -> dict:
    """Chamfer both ways (metres, point to surface): the fused vertices to the scene mesh, and points of the
    scene surface the views see within CHECK_DEPTH to the fused mesh (farther, the rays are too sparse for
    a 2-voxel surface: at 128 pixels over 60 degrees they are 4.9 cm apart at 6 m)."""
    from ver_sim import fusion
    from ver_sim.labels import sample_surface

    scene, _ = sample_surface(scan.mesh.vertices, scan.mesh.faces, 0.05)
    if len(scene) > 400_000:                      # a fixed subsample keeps a whole scan's check to a minute
        scene = scene[np.random.default_rng(0).choice(len(scene), 400_000, replace=False)]
    seen = fusion.visible_surface(scene, views, max_depth=CHECK_DEPTH)
    to_scene = fusion.distance_to_mesh(mesh["vertices"], scan.mesh.vertices, scan.mesh.faces)
    to_fused = fusion.distance_to_mesh(scene[seen], mesh["vertices"], mesh["faces"])
    return {"fused_to_scene_mean_m": round(float(to_scene.mean()), 4),
            "fused_to_scene_p95_m": round(float(np.percentile(to_scene, 95)), 4),
            "seen_scene_to_fused_mean_m": round(float(to_fused.mean()), 4),
            "seen_scene_to_fused_p95_m": round(float(np.percentile(to_fused, 95)), 4),
            "seen_scene_points": int(seen.sum())}


def cli() -> None:
    """The console command `ver-fuse`: main() with input errors as one line and exit code 2."""
    from ver_sim.cli import run

    run(main)


if __name__ == "__main__":
    cli()
