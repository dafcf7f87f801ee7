"""Dataset rendering throughput (viewpoints/s) with 1 and 2 workers, on the same scans.

    python benchmarks/bench_dataset.py [--houses 2] [--limit 6] [--size 224]

Each run renders and labels the first --limit viewpoints of each train house of a tiny procedural
benchmark with the 36-view rig into a fresh folder; the time includes process start, the shader
compile and the scene grid build of each scan, as a user's run would.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--houses", type=int, default=2)
    ap.add_argument("--limit", type=int, default=6)
    ap.add_argument("--size", type=int, default=224)
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp())
    subprocess.run([sys.executable, "scripts/make_benchmark.py", "--out", str(tmp / "b"), "--train-houses", str(args.houses),
                    "--val-unseen-houses", "1", "--test-houses", "1", "--paths-per-house", "4"], check=True, capture_output=True)
    for workers in (1, 2):
        t = time.perf_counter()
        subprocess.run([sys.executable, "scripts/render_dataset.py", "--data", str(tmp / "b"), "--split", "train",
                        "--out", str(tmp / f"ds{workers}"), "--limit", str(args.limit), "--width", str(args.size),
                        "--height", str(args.size), "--workers", str(workers)], check=True, capture_output=True)
        dt = time.perf_counter() - t
        n = args.houses * args.limit
        print(f"workers={workers}: {n} viewpoints in {dt:.1f} s = {n / dt:.2f} viewpoints/s")


if __name__ == "__main__":
    main()
