"""What a house's size costs: per-viewpoint render, label and dataset costs and a worker's peak memory, against the
mesh's faces and the house's viewpoints, in one run.

    python benchmarks/bench_scale.py [--faces 4e3 1e5 1e6 3e6] [--viewpoints 40 120 350] [--sample 2] [--size 224]
                                     [--json FILE]

Houses: for each --viewpoints target the Matterport3D-shaped house (`--shape mp3d`, seed 0) nearest it in
viewpoints among CANDIDATES (the first twelve houses of the seed, and its house 138, of 376 viewpoints, the first
above 350 of the seed's houses); for each --faces target the
same house written with `make_scenes.py --mesh-edge`'s dense mesh at the edge that gives about that many faces (the
lowest target: the house's own primitives, a few thousand to a few tens of thousands of faces; its row says how
many). Each (house, faces) pair runs in a fresh process (python benchmarks/bench_scale.py --child ...), so that its
peak memory (ru_maxrss) is its own. Its first task is a render_dataset.py worker's (the scene grid, one
segmentation renderer, dataset.write_scan): the peak then is a worker's; the bench's own renderers come after.

Per pair, on --sample viewpoints spread over the graph (36 views at --size, the dataset's rig), after a warm-up:
- once per scan: writing the house files, Scan.load, the scene grid (labels.build_scene_grid), the segmentation and
  the textured renderers' set-up;
- per viewpoint: the segmentation render (Renderer.render, frustum-culled as by default) and the same without
  culling (Renderer(cull=False)), the textured render (Renderer(mesh="textured")), mesh
  labels (LabelMaker.viewpoint from the scene grid), accumulated labels (LabelMaker(method="accumulate") from the
  viewpoint's rendered views), and dataset writing (dataset.write_scan: render, labels, visibility masks, HDF5).
Then the table, a row a pair, and each per-viewpoint cost as a ratio to the smallest mesh's on the same house.
"""
from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve()
CANDIDATES = [*range(12), 138]     # houses of seed 0: the first twelve (37-275 viewpoints) and one of 376


def _house(seed: int, i: int):
    from ver_sim.scene.storeys import generate_storeyed_house

    return generate_storeyed_house(seed, CANDIDATES[i])


def pick_houses(targets: list[int], seed: int = 0) -> dict[int, int]:
    """{viewpoint target: candidate index}: the candidate nearest each target in viewpoints."""
    counts = []
    for i in range(len(CANDIDATES)):
        counts.append(len(_house(seed, i).viewpoint_ids))
    return {t: int(np.argmin([abs(c - t) for c in counts])) for t in targets}


def _faces(h, edge) -> int:
    from ver_sim.scene.procedural import to_formats

    return len(to_formats(h, edge)[1].faces)


def edge_for(h, faces: float) -> float | None:
    """The --mesh-edge that gives about `faces` faces (None where the primitives have that many already): the
    faces of a dense mesh go as 1 / edge^2, measured at 0.2 m and then corrected once."""
    base = _faces(h, None)
    if faces <= base * 1.5:
        return None
    edge = 0.2 * np.sqrt(_faces(h, 0.2) / faces)
    return float(edge * np.sqrt(_faces(h, edge) / faces))


def child(seed: int, index: int, edge: float | None, sample: int, size: int) -> dict:
    """One (house, mesh) pair measured in this process (module docstring)."""
    from ver_sim.dataset import write_scan
    from ver_sim.geometry import DEFAULT_LABEL_GRIDS
    from ver_sim.labels import LabelMaker
    from ver_sim.render import CameraRig, Renderer
    from ver_sim.scene.procedural import write_house_files
    from ver_sim.scene.scan import Scan

    out, once = {}, {}
    root = Path(tempfile.mkdtemp())
    h = _house(seed, index)
    t = time.perf_counter()
    write_house_files(h, root, edge=edge)
    once["write_files"] = time.perf_counter() - t
    t = time.perf_counter()
    scan = Scan.load(root, h.scan)
    once["load"] = time.perf_counter() - t
    t = time.perf_counter()
    labels = LabelMaker(scan)
    once["scene_grid"] = time.perf_counter() - t
    rig = CameraRig(width=size, height=size)
    t = time.perf_counter()
    seg = Renderer(scan, rig, cull=True)
    once["renderer"] = time.perf_counter() - t
    vids = scan.graph.viewpoints
    picks = [vids[int(k)] for k in np.linspace(0, len(vids) - 1, sample + 1).round()]
    warm, picks = picks[0], picks[1:]
    seg.render(warm)                                                    # shaders compiled, caches warm
    times = {k: 0.0 for k in ("render", "render_unculled", "render_textured", "mesh_labels", "accumulated_labels",
                              "write")}
    t = time.perf_counter()                 # a render_dataset.py worker's work: one renderer, the scene grid, HDF5
    write_scan(scan, seg, labels, DEFAULT_LABEL_GRIDS, root / "ds", picks)
    times["write"] = time.perf_counter() - t
    out["worker_peak_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    t = time.perf_counter()
    tex = Renderer(scan, rig, mesh="textured")
    once["textured_renderer"] = time.perf_counter() - t
    plain = Renderer(scan, rig, cull=False)
    acc = LabelMaker(scan, method="accumulate")
    tex.render(warm), plain.render(warm)
    for vid in picks:
        t = time.perf_counter()
        views = seg.render(vid)
        times["render"] += time.perf_counter() - t
        t = time.perf_counter()
        plain.render(vid)
        times["render_unculled"] += time.perf_counter() - t
        t = time.perf_counter()
        tex.render(vid)
        times["render_textured"] += time.perf_counter() - t
        t = time.perf_counter()
        labels.viewpoint(vid, DEFAULT_LABEL_GRIDS)
        times["mesh_labels"] += time.perf_counter() - t
        t = time.perf_counter()
        acc.viewpoint(vid, DEFAULT_LABEL_GRIDS, views)
        times["accumulated_labels"] += time.perf_counter() - t
    out.update({k: v / len(picks) for k, v in times.items()})
    out.update(once)
    out.update({"scan": h.scan, "viewpoints": len(vids), "faces": int(len(scan.mesh.faces)), "edge": edge,
                "grid_mb": labels.grid.labels.nbytes / 1e6, "grid_shape": list(labels.grid.labels.shape),
                "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, "sample": len(picks)})
    seg.close(), tex.close(), plain.close()
    return out


COLUMNS = [("viewpoints", "vps", "{:d}"), ("faces", "faces", "{:,d}"), ("render", "render s/vp", "{:.3f}"),
           ("render_unculled", "unculled s/vp", "{:.3f}"),
           ("render_textured", "textured s/vp", "{:.3f}"), ("mesh_labels", "mesh labels s/vp", "{:.3f}"),
           ("accumulated_labels", "accumulated s/vp", "{:.3f}"), ("write", "dataset s/vp", "{:.3f}"),
           ("scene_grid", "scene grid s", "{:.1f}"), ("renderer", "renderers s", "{:.1f}"),
           ("worker_peak_gb", "worker peak GB", "{:.2f}"), ("peak_rss_gb", "bench peak GB", "{:.2f}")]
PER_VP = ("render", "render_unculled", "render_textured", "mesh_labels", "accumulated_labels", "write")


def table(rows: list[dict]) -> str:
    lines = ["| " + " | ".join(c[1] for c in COLUMNS) + " | per-vp cost / smallest mesh's (render, unculled, "
             "textured, mesh labels, accumulated, dataset) |", "|" + "---|" * (len(COLUMNS) + 1)]
    base = {}
    for r in rows:
        b = base.setdefault(r["scan"], r)
        r = {**r, "renderer": r["renderer"] + r["textured_renderer"]}
        ratios = " / ".join(f"{r[k] / b[k]:.2f}" for k in PER_VP)
        lines.append("| " + " | ".join(f.format(r[k]) for k, _, f in COLUMNS) + f" | {ratios} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> list[dict] | dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--faces", type=float, nargs="+", default=[4e3, 1e5, 1e6, 3e6])
    ap.add_argument("--viewpoints", type=int, nargs="+", default=[40, 120, 350])
    ap.add_argument("--sample", type=int, default=2, help="viewpoints measured a pair")
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="write the rows here too")
    ap.add_argument("--child", nargs=2, metavar=("INDEX", "EDGE"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        edge = None if args.child[1] == "none" else float(args.child[1])
        print(json.dumps(child(args.seed, int(args.child[0]), edge, args.sample, args.size)))
        return {}
    print(f"{platform.node()}, {platform.processor() or platform.machine()}, {time.strftime('%Y-%m-%d')}", flush=True)
    houses = pick_houses(args.viewpoints, args.seed)
    rows = []
    for target, index in houses.items():
        h = _house(args.seed, index)
        for faces in sorted(args.faces):
            edge = edge_for(h, faces)
            r = subprocess.run([sys.executable, str(HERE), "--child", str(index), "none" if edge is None else f"{edge:.5f}",
                                "--sample", str(args.sample), "--size", str(args.size), "--seed", str(args.seed)],
                               capture_output=True, text=True)
            if r.returncode:
                print(f"house {index} ({target} viewpoints), {faces:.0f} faces: failed\n{r.stderr[-2000:]}", flush=True)
                rows.append({"scan": h.scan, "target_faces": faces, "failed": r.stderr[-300:]})
                continue
            rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
            print(json.dumps(rows[-1]), flush=True)
    ok = [r for r in rows if "failed" not in r]
    print(table(ok), end="")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
