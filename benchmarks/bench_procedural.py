"""Time to generate one procedural house (layout, furniture, viewpoints, graph) and write its files.

    python benchmarks/bench_procedural.py [--houses 20]
"""
from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from ver_sim.scene.procedural import generate_house, write_house_files


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--houses", type=int, default=20)
    args = ap.parse_args(argv)
    root = tempfile.mkdtemp()
    gen, wr = [], []
    for i in range(args.houses):
        t = time.perf_counter()
        h = generate_house(0, i)
        gen.append(time.perf_counter() - t)
        t = time.perf_counter()
        write_house_files(h, root)
        wr.append(time.perf_counter() - t)
    print(f"generate: median {np.median(gen):.2f} s, max {np.max(gen):.2f} s over {args.houses} houses; "
          f"write: median {np.median(wr) * 1000:.0f} ms")


if __name__ == "__main__":
    main()
