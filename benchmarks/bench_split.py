"""One big scan rendered by one worker and by several: render_dataset.py's cut of a scan into parts, timed side by
side in one run on the same viewpoints.

    python benchmarks/bench_split.py --data DIR --split SPLIT [--limit 40] [--workers 2] [--size 96] [--json FILE]

For each of `--workers 1` and `--workers N` (in that order, each into a fresh folder), the wall time of a whole
`render_dataset.py` run over the first --limit viewpoints of the split's scans (one scan, for the cut to matter:
with N workers it is rendered in N parts and merged), then whether the two files hold the same arrays. A part
loads the scan and builds its scene grid again, which the ratio includes. The house of docs/results/speed.md:

    python scripts/make_scenes.py --out $S --houses 1 --first 138 --seed 0 --shape mp3d --mesh-edge 0.0902
    python benchmarks/bench_split.py --data $S --split train --limit 40
"""
from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

REPO = Path(__file__).resolve().parents[1]


def same_arrays(a: Path, b: Path) -> bool:
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        names = []
        fb.visititems(lambda k, o: names.append(k) if isinstance(o, h5py.Dataset) else None)
        return bool(names) and all(k in fa and np.array_equal(fa[k][()], fb[k][()]) for k in names)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="train")
    ap.add_argument("--limit", type=int, default=40, help="the first K viewpoints of each scan")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--size", type=int, default=96, help="view width and height (pixels)")
    ap.add_argument("--json", help="write the result here too")
    args = ap.parse_args(argv)
    print(f"{platform.node()}, {platform.processor() or platform.machine()}, {time.strftime('%Y-%m-%d')}", flush=True)
    res = {"limit": args.limit, "size": args.size, "workers": args.workers}
    with tempfile.TemporaryDirectory() as tmp:
        outs = {}
        for w in (1, args.workers):
            out = Path(tmp) / f"w{w}"
            cmd = [sys.executable, str(REPO / "scripts" / "render_dataset.py"), "--data", args.data, "--split",
                   args.split, "--out", str(out), "--limit", str(args.limit), "--width", str(args.size), "--height",
                   str(args.size), "--workers", str(w)]
            t0 = time.time()
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode:
                raise SystemExit(f"render_dataset.py --workers {w} failed:\n{r.stderr[-2000:]}")
            res[f"seconds_{w}"] = round(time.time() - t0, 1)
            outs[w] = sorted(out.glob("*.h5"))
            print(f"--workers {w}: {res[f'seconds_{w}']} s", flush=True)
        res["speedup"] = round(res["seconds_1"] / res[f"seconds_{args.workers}"], 2)
        res["same_arrays"] = all(same_arrays(a, b) for a, b in zip(outs[1], outs[args.workers]))
    print(json.dumps(res))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
