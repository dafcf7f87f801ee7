"""Dataset rendering throughput (viewpoints/s): the stages of one worker measured in one run, then whole runs.

    python benchmarks/bench_dataset.py [--houses 2] [--limit 6] [--size 224] [--steady 8]

1. Steady state, in this process, one scan, the 36-view rig: the renderer alone, the labels alone, the
   visibility masks alone, then `write_scan` end to end (render, labels, masks, compressed checksummed
   HDF5; labels, masks and writing of one viewpoint overlap the rendering of the next). The writer's
   overhead is write_scan's time over the sum of the three, less 1: 0 would mean writing is free,
   negative that the overlap hides part of the work.
2. Whole runs of scripts/render_dataset.py with 1 and 2 workers on the first --limit viewpoints of each
   train house of a tiny procedural benchmark, into fresh folders: the time includes process start, the
   shader compile and the scene-grid build of each scan, as a user's run would.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def steady(bench: Path, n: int, size: int, out: Path) -> None:
    from ver_sim.dataset import write_scan
    from ver_sim.geometry import DEFAULT_LABEL_GRIDS
    from ver_sim.labels import LabelMaker
    from ver_sim.render import CameraRig, Renderer
    from ver_sim.scene.scan import Scan

    scan = Scan.load(bench, json.loads((bench / "splits.json").read_text())["train"][0])
    vids = scan.graph.viewpoints[:n]
    renderer = Renderer(scan, CameraRig(width=size, height=size))
    labels = LabelMaker(scan)
    renderer.render(vids[0])                                      # shaders compiled, caches warm
    from ver_sim import fusion

    times = {"render": [], "labels": [], "visibility": [], "write_scan": []}
    views = {v: renderer.render(v) for v in vids}
    for rep in range(3):                                          # interleaved, so drift hits all alike
        t = time.perf_counter()
        for v in vids:
            renderer.render(v)
        times["render"].append(time.perf_counter() - t)
        t = time.perf_counter()
        for v in vids:
            labels.viewpoint(v, DEFAULT_LABEL_GRIDS)
        times["labels"].append(time.perf_counter() - t)
        t = time.perf_counter()
        for v in vids:
            fusion.visibility_levels(views[v], scan.viewpoint_position(v), list(DEFAULT_LABEL_GRIDS))
        times["visibility"].append(time.perf_counter() - t)
        t = time.perf_counter()
        write_scan(scan, renderer, labels, DEFAULT_LABEL_GRIDS, out / f"rep{rep}", vids)
        times["write_scan"].append(time.perf_counter() - t)
    best = {k: min(v) / n for k, v in times.items()}
    size_mb = (out / "rep0" / f"{scan.id}.h5").stat().st_size / n / 1e6
    print(f"steady state, {n} viewpoints of {scan.id}, 36 views at {size}x{size} (best of 3, s per viewpoint):")
    work = best["render"] + best["labels"] + best["visibility"]
    print(f"  render {best['render']:.3f}  labels {best['labels']:.3f}  visibility masks {best['visibility']:.3f}  "
          f"sum {work:.3f}  write_scan {best['write_scan']:.3f} "
          f"= {1 / best['write_scan']:.2f} viewpoints/s, {size_mb:.1f} MB per viewpoint")
    print(f"  writer overhead over render + labels + masks: {best['write_scan'] / work - 1:+.0%}")
    renderer.close()


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--houses", type=int, default=2)
    ap.add_argument("--limit", type=int, default=6)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--steady", type=int, default=8, help="viewpoints of the steady-state run")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp())
    subprocess.run([sys.executable, "scripts/make_benchmark.py", "--out", str(tmp / "b"), "--train-houses", str(args.houses),
                    "--val-unseen-houses", "1", "--test-houses", "1", "--paths-per-house", "4"], check=True, capture_output=True)
    steady(tmp / "b", args.steady, args.size, tmp / "steady")
    for workers in (1, 2):
        t = time.perf_counter()
        subprocess.run([sys.executable, "scripts/render_dataset.py", "--data", str(tmp / "b"), "--split", "train",
                        "--out", str(tmp / f"ds{workers}"), "--limit", str(args.limit), "--width", str(args.size),
                        "--height", str(args.size), "--workers", str(workers)], check=True, capture_output=True)
        dt = time.perf_counter() - t
        n = args.houses * args.limit
        print(f"whole run, workers={workers}: {n} viewpoints in {dt:.1f} s = {n / dt:.2f} viewpoints/s")


if __name__ == "__main__":
    main()
