"""Render every viewpoint of a split's scans with all labels: one HDF5 file per scan.

    python scripts/render_dataset.py --data DIR --split SPLIT --out OUT [--limit K] [--workers N] [--shard i/n]
    python scripts/render_dataset.py --out OUT --verify

Rig flags as the renderer's dataclass: --headings 12 --elevations -30,0,30 --width 224 --height 224 --vfov 60.
Resumable: complete files are skipped, partial ones redone; written under a temporary name and
renamed. `--shard i/n` (or RANK and WORLD_SIZE from the environment) renders the scans i, i+n, ...
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import queue
import sys
import time
from pathlib import Path

from tqdm import tqdm

from ver_sim.dataset import DatasetError, is_complete, verify_file, write_scan
from ver_sim.episodes import dataset_file, load_r2r
from ver_sim.geometry import DEFAULT_LABEL_GRIDS
from ver_sim.render import CameraRig


def split_scans(data: Path, split: str) -> list[str]:
    sp = data / "splits.json"
    if sp.exists():
        splits = json.loads(sp.read_text())
        if split not in splits:
            raise DatasetError(f"{sp}: no split {split!r} (it has {sorted(splits)})")
        return sorted(splits[split])
    f = dataset_file(data, "r2r", split)
    if f.exists():
        return sorted({e.scan for e in load_r2r(f)})
    raise DatasetError(f"{data}: neither splits.json nor {f.relative_to(data)} names the scans of split {split!r}")


def parse_shard(text: str | None) -> tuple[int, int]:
    if text is None:
        return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise SystemExit(f"--shard takes i/n (e.g. 0/4), got {text!r}") from None
    if not 0 <= i < n:
        raise SystemExit(f"--shard {text}: i must be in 0..n-1")
    return i, n


def _render_one(job, progress=None):
    data, scan_id, out, rig, limit, q = job
    from ver_sim.labels import LabelMaker
    from ver_sim.render import Renderer
    from ver_sim.scene.scan import Scan

    scan = Scan.load(data, scan_id)
    vids = scan.graph.viewpoints[:limit] if limit else scan.graph.viewpoints
    renderer = Renderer(scan, rig)
    labels = LabelMaker(scan, cache_dir=Path(out) / ".cache")
    if progress is None and q is not None:
        progress = q.put
    write_scan(scan, renderer, labels, DEFAULT_LABEL_GRIDS, out, vids, progress=progress)
    renderer.close()
    return scan_id, len(vids)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", help="benchmark root (v1/scans, connectivity, splits.json or R2R/)")
    ap.add_argument("--split", default="train")
    ap.add_argument("--out", required=True)
    ap.add_argument("--headings", type=int, default=12)
    ap.add_argument("--elevations", default="-30,0,30", help="degrees, ascending, comma-separated")
    ap.add_argument("--width", type=int, default=224)
    ap.add_argument("--height", type=int, default=224)
    ap.add_argument("--vfov", type=float, default=60.0)
    ap.add_argument("--limit", type=int, help="the first K viewpoints of each scan")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--shard", help="i/n: this machine's share of the scans")
    ap.add_argument("--verify", action="store_true", help="check every file in --out and name the bad ones")
    argv = list(sys.argv[1:] if argv is None else argv)
    for i, a in enumerate(argv[:-1]):        # `--elevations -30,0,30`: argparse would read -30,0,30 as a flag
        if a == "--elevations":
            argv[i:i + 2] = [f"--elevations={argv[i + 1]}"]
            break
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.verify:
        if not out.is_dir():
            print(f"render_dataset.py: --out {out}: no such folder (nothing to verify)", file=sys.stderr)
            return 2
        files = sorted(out.glob("*.h5"))
        bad = [p for f in files for p in verify_file(f)]
        bad += [f"{t}: a stale temporary file of an interrupted render: delete it" for t in sorted(out.glob(".*.tmp"))]
        for p in bad:
            print(p)
        print(f"verified {len(files)} files: {'all good' if not bad else f'{len(bad)} problems'}")
        return 1 if bad else 0
    if not args.data:
        ap.error("--data is required unless --verify")
    data = Path(args.data)
    rig = CameraRig(args.headings, tuple(float(x) for x in args.elevations.split(",")), args.width, args.height, args.vfov)
    rank, world = parse_shard(args.shard)
    scans = split_scans(data, args.split)[rank::world]
    todo = [s for s in scans if not is_complete(out / f"{s}.h5")]
    print(f"[render_dataset] split {args.split}: {len(scans)} scans in shard {rank}/{world}, "
          f"{len(scans) - len(todo)} already complete, {len(todo)} to render")
    if not todo:
        return 0
    from ver_sim.scene.connectivity import connectivity_path, read_connectivity

    total = 0
    for s in todo:
        n = int(read_connectivity(connectivity_path(data, s)).included.sum())
        total += min(n, args.limit) if args.limit else n
    t0 = time.time()
    ctx = mp.get_context("spawn")
    with tqdm(total=total, desc="viewpoints", unit="vp") as bar:
        if args.workers <= 1:
            for s in todo:
                _render_one((data, s, out, rig, args.limit, None), progress=bar.update)
        else:
            q = ctx.Manager().Queue()
            with ctx.Pool(args.workers) as pool:
                res = pool.map_async(_render_one, [(data, s, out, rig, args.limit, q) for s in todo])
                done = 0
                while done < total and not (res.ready() and q.empty()):
                    try:
                        done += q.get(timeout=0.5)
                        bar.update(1)
                    except queue.Empty:
                        pass
                res.get()                      # re-raises a worker's error
    dt = time.time() - t0
    print(f"[render_dataset] {total} viewpoints in {dt:.1f} s ({total / dt:.2f} viewpoints/s) -> {out}")
    return 0


def cli() -> int:
    """main() with the project's input errors as one line on stderr and exit code 2, not a traceback."""
    from ver_sim.scene.errors import SceneFormatError

    try:
        return main()
    except (SceneFormatError, DatasetError, ValueError, FileNotFoundError) as e:
        print(f"render_dataset.py: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(cli())
