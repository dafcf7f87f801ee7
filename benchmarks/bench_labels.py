"""The two label methods side by side: time per viewpoint, and how far apart their labels are.

    python benchmarks/bench_labels.py [--houses 3] [--viewpoints 8] [--seed 0] [--width 224] [--neighbours]

Per viewpoint of procedural houses (the dataset's 36-view rig): the views rendered once, then
- mesh: LabelMaker.viewpoint from the scan grid (built once per scan, its build reported apart),
- accumulate: LabelMaker(method="accumulate") from the rendered views (paper §3.4; with --neighbours also
  the views of the viewpoint's graph neighbours, rendered beforehand and not timed),
- afresh: the mesh cropped to the 12 x 12 x 3.5 m volume and voxelized by trimesh at 0.1 m (surface only),
all in one process on the same viewpoints, interleaved. Agreement: per-class IoU between the two methods'
occupancy at every level, over all cells (the amodal volume) and over the cells some view observes
(visibility mask); boxes: how many of the mesh method's boxes the accumulation finds, and the 3D IoU of
the two boxes of each object both have.
"""
from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

import numpy as np
import trimesh


def afresh(scan, centre: np.ndarray) -> int:
    v, f = scan.mesh.vertices, scan.mesh.faces
    lo, hi = centre + [-6, -6, -1.5], centre + [6, 6, 2.0]
    tri = v[f]
    keep = np.all((tri.max(1) >= lo) & (tri.min(1) <= hi), axis=1)
    vox = trimesh.Trimesh(v, f[keep], process=False).voxelized(pitch=0.1)
    return int(vox.filled_count)


def main(argv=None) -> None:
    from ver_sim import fusion
    from ver_sim.categories import CLASS_NAMES, IGNORE, NUM_CLASSES
    from ver_sim.geometry import DEFAULT_LABEL_GRIDS, box3d_iou
    from ver_sim.labels import LabelMaker
    from ver_sim.render import CameraRig, Renderer
    from ver_sim.scene.procedural import generate_house, write_house_files
    from ver_sim.scene.scan import Scan

    ap = argparse.ArgumentParser()
    ap.add_argument("--houses", type=int, default=3)
    ap.add_argument("--viewpoints", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--width", type=int, default=224)
    ap.add_argument("--neighbours", action="store_true", help="accumulate the graph neighbours' views too")
    args = ap.parse_args(argv)
    rig = CameraRig(width=args.width, height=args.width)
    root = tempfile.mkdtemp()
    t_mesh, t_acc, t_fresh, t_build = [], [], [], []
    keys = [g.key() for g in DEFAULT_LABEL_GRIDS]
    conf = {(k, m): np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64) for k in keys for m in ("all", "observed")}
    box_iou, n_mesh_boxes, n_found = [], 0, 0
    for i in range(args.houses):
        h = generate_house(args.seed, i)
        write_house_files(h, root, textured=False)
        scan = Scan.load(root, h.scan)
        renderer = Renderer(scan, rig)
        t = time.perf_counter()
        mesh = LabelMaker(scan)
        t_build.append(time.perf_counter() - t)
        acc = LabelMaker(scan, method="accumulate")
        vids = scan.graph.viewpoints[: args.viewpoints]
        cache: dict[str, dict] = {}

        def views_of(v):
            if v not in cache:
                cache[v] = renderer.render(v)
            return cache[v]

        first = views_of(vids[0])
        mesh.viewpoint(vids[0]), acc.viewpoint(vids[0], views=first), afresh(scan, scan.viewpoint_position(vids[0]))
        for vid in vids:
            own = views_of(vid)
            views = [own] + ([views_of(n) for n in scan.graph.graph.neighbors(vid)] if args.neighbours else [])
            c = scan.viewpoint_position(vid)
            t = time.perf_counter()
            m = mesh.viewpoint(vid)
            t_mesh.append(time.perf_counter() - t)
            t = time.perf_counter()
            a = acc.viewpoint(vid, views=views)
            t_acc.append(time.perf_counter() - t)
            t = time.perf_counter()
            afresh(scan, c)
            t_fresh.append(time.perf_counter() - t)
            vis = fusion.visibility_levels(own, c, list(m.grids.values()))
            for k in keys:
                mm, aa = m.occupancy[k].astype(np.int64), a.occupancy[k].astype(np.int64)
                ok = (mm != IGNORE) & (aa != IGNORE)
                for mode, mask in (("all", ok), ("observed", ok & (vis[k] == fusion.OBSERVED) if k in vis else None)):
                    if mask is not None:
                        conf[k, mode] += np.bincount(mm[mask] * NUM_CLASSES + aa[mask],
                                                     minlength=NUM_CLASSES ** 2).reshape(NUM_CLASSES, NUM_CLASSES)
            n_mesh_boxes += len(m.boxes)
            for j, inst in enumerate(a.box_instances):
                if inst in m.box_instances:
                    n_found += 1
                    q = list(m.box_instances).index(inst)
                    box_iou.append(box3d_iou(a.boxes[j:j + 1], m.boxes[q:q + 1])[0, 0])
        renderer.close()
    n = len(t_mesh)
    print(f"machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} cores; "
          f"{args.houses} houses x {args.viewpoints} viewpoints of seed {args.seed}, {rig.n_views} views "
          f"{rig.width}x{rig.height}{', with the neighbours views' if args.neighbours else ''}")
    print(f"scene grid build (mesh method, once per scan, 0.05 m): median {np.median(t_build):.2f} s")
    print(f"mesh labels, all levels + boxes + layout, per viewpoint: median {np.median(t_mesh) * 1000:.0f} ms over {n}")
    print(f"accumulated labels, the same, per viewpoint:           median {np.median(t_acc) * 1000:.0f} ms")
    print(f"trimesh voxelize afresh at 0.1 m, per viewpoint:       median {np.median(t_fresh) * 1000:.0f} ms")
    print(f"ratio accumulate / mesh: {np.median(t_acc) / np.median(t_mesh):.1f}x; afresh / mesh: "
          f"{np.median(t_fresh) / np.median(t_mesh):.1f}x")
    print(f"boxes: the accumulation finds {n_found} of the mesh method's {n_mesh_boxes} "
          f"({n_found / max(n_mesh_boxes, 1):.0%}); 3D IoU of the two boxes of each: mean {np.mean(box_iou):.3f}, "
          f"median {np.median(box_iou):.3f}")
    print("\nper-class IoU between the methods (%); occupied = any class; '-' where neither has the class")
    names = CLASS_NAMES[1:]
    print("| level | cells | occupied | " + " | ".join(names) + " |")
    print("|---" * (len(names) + 3) + "|")
    for k in keys:
        for mode in ("all", "observed"):
            cm = conf[k, mode]
            if cm.sum() == 0:
                continue
            occ_i = cm[1:, 1:].sum()
            occ_u = cm.sum() - cm[0, 0]
            row = []
            for c in range(1, NUM_CLASSES):
                u = cm[c].sum() + cm[:, c].sum() - cm[c, c]
                row.append(f"{100 * cm[c, c] / u:.1f}" if u else "-")
            print(f"| {k} | {mode} | {100 * occ_i / occ_u:.1f} | " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
