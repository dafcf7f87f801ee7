"""Render every viewpoint of a split's scans with all labels: one HDF5 file per scan.

    python scripts/render_dataset.py --data DIR --split SPLIT --out OUT [--limit K] [--workers N] [--shard i/n]
        [--labels mesh|accumulate] [--mesh segmentation|textured]
    python scripts/render_dataset.py --out OUT --verify

Rig flags as the renderer's dataclass: --headings 12 --elevations -30,0,30 --width 224 --height 224 --vfov 60.
Resumable: a complete file whose recorded request (rig, grids, label version, viewpoint list, digest
of the scene files) matches this run's is skipped; one made otherwise is refused by name, or rendered
again with --overwrite (the old file stays until the new one is complete). Each file is written under
a temporary name and renamed. Workers end with their parent; SIGTERM or Ctrl-C removes the temporaries,
and a run sweeps those a killed run left. `--shard i/n` (or RANK and WORLD_SIZE from the environment)
renders the scans i, i+n, ... With --workers N, a scan of more than its share of the viewpoints (all of them
over N) is rendered in parts by several workers and merged into its one file when they are done (the same
arrays as one worker's), so that one big house keeps every worker busy.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import queue
import select
import signal
import sys
import threading
import time
from pathlib import Path


from ver_sim import cli as arg
from ver_sim.dataset import (DatasetError, is_complete, merge_parts, part_path, request, request_mismatch, verify_file,
                             write_scan)
from ver_sim.episodes import dataset_file, load_r2r
from ver_sim.geometry import DEFAULT_LABEL_GRIDS
from ver_sim.io import sweep_stale, temporaries
from ver_sim.outputs import check_file, claim, command
from ver_sim.progress import progress
from ver_sim.scene.errors import InputError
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
        raise InputError(f"--shard takes i/n (e.g. 0/4), got {text!r}") from None
    if not 0 <= i < n:
        raise InputError(f"--shard {text}: i must be in 0..n-1")
    return i, n


_PROGRESS = None       # a worker's queue of finished-viewpoint counts for the parent's progress bar


def _render_one(job, progress=None):
    data, scan_id, out, rig, vids, label_method, mesh, final = job
    from ver_sim.labels import LabelMaker
    from ver_sim.render import Renderer
    from ver_sim.scene.scan import Scan

    scan = Scan.load(data, scan_id)
    renderer = Renderer(scan, rig, mesh=mesh)
    try:
        labels = LabelMaker(scan, cache_dir=Path(out) / ".cache", method=label_method)
        if progress is None and _PROGRESS is not None:
            progress = _PROGRESS.put
        write_scan(scan, renderer, labels, DEFAULT_LABEL_GRIDS, out, vids, progress=progress, final=final)
    finally:
        renderer.close()
    return scan_id, len(vids)


_ENDING = False


def _exit_on_signal(signum, frame):
    """SIGTERM: unwind (write_scan's `finally` removes its temporary file); once only, so a second signal
    does not cut the unwinding short."""
    global _ENDING
    if not _ENDING:
        _ENDING = True
        raise SystemExit(128 + signum)


def _worker_init(progress, parent: int) -> None:
    """A pool worker: SIGTERM unwinds, Ctrl-C is the parent's to handle, and the worker ends when its parent
    dies, however it dies.

    A signal sent to the process may be taken by any of its threads (the renderer's, the writer's, the
    queue's), and then a main thread blocked in a lock never sees it: a watcher thread hears every signal
    (the wakeup fd) and the parent's death (its pid), and re-sends SIGTERM to the main thread itself; if
    the worker still lives 10 s later it exits hard (the parent, or the next run, sweeps its temporary)."""
    global _PROGRESS
    _PROGRESS = progress
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_on_signal)
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))     # PR_SET_PDEATHSIG (Linux)
    except (OSError, AttributeError):
        pass
    r, w = os.pipe()
    os.set_blocking(w, False)
    signal.set_wakeup_fd(w)
    main = threading.main_thread().ident

    def watch():
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM, signal.SIGINT})
        while os.getppid() == parent:
            if select.select([r], [], [], 0.5)[0] and int(signal.SIGTERM) in os.read(r, 64):
                break
        signal.pthread_kill(main, signal.SIGTERM)
        time.sleep(10)
        os._exit(128 + signal.SIGTERM)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


def plan(data: Path, scans: list[str], out: Path, rig: CameraRig, limit: int | None, overwrite: bool,
         label_method: str = "mesh", mesh: str = "segmentation"):
    """(todo, skipped, mismatched): the scans to render with their viewpoint ids; the complete files whose
    recorded request (rig, grids, label version and method, picture source, viewpoints, scene files' digest)
    matches this one; and the complete files made otherwise, each with the fields that differ (re-rendered
    only with --overwrite)."""
    from ver_sim.render import lights_mode, pictures_digest
    from ver_sim.scene.house import read_house
    from ver_sim.scene.connectivity import connectivity_path, read_connectivity
    from ver_sim.scene.scan import scene_digest, source_files
    from ver_sim.scene.textured import find_textured_mesh, mesh_dir

    todo, skipped, mismatched = [], [], []
    for s in scans:
        conn = read_connectivity(connectivity_path(data, s))
        vids = [v for v, inc in zip(conn.image_ids, conn.included) if inc]
        vids = vids[:limit] if limit else vids
        textured = None
        if mesh == "textured":
            textured = find_textured_mesh(data, s)
            if textured is None:
                raise DatasetError(f"{mesh_dir(data, s)}: scan {s} has no textured mesh; copy its matterport_mesh "
                                   "folder there, or render with --mesh segmentation")
        path = out / f"{s}.h5"
        if path.exists() and not is_complete(path):      # an incomplete dataset file, or a file of another kind
            check_file(path, "dataset file", overwrite)
        if is_complete(path):
            want = request(s, pictures_digest(scene_digest(data, s), textured), rig, DEFAULT_LABEL_GRIDS, vids,
                           label_method, mesh, lights_mode(len(read_house(source_files(data, s)[0]).regions)))
            diff = request_mismatch(path, want)
            if not diff:
                skipped.append(s)
                continue
            mismatched.append((path, diff))
            if not overwrite:
                continue
        todo.append((s, vids))
    return todo, skipped, mismatched


def split_jobs(todo: list[tuple[str, list[str]]], workers: int) -> dict[str, int]:
    """How many parts each scan of `todo` is rendered in by `workers` processes: a scan of more viewpoints than
    its workers' fair share (all of them over `workers`, rounded up) is cut into shares of about that size, so
    that one big house does not leave the other workers idle (one part per scan where the scans are many and
    alike). Each part loads the scan and builds its labels again: the price of the cut."""
    if workers <= 1 or not todo:
        return {s: 1 for s, _ in todo}
    share = -(-sum(len(v) for _, v in todo) // workers)
    return {s: max(1, min(len(v), -(-len(v) // share))) for s, v in todo}


def _sweep(out: Path) -> list[Path]:
    """Remove the temporaries that dead processes of this host left in the dataset folder and its label cache."""
    return [t for folder in (out, out / ".cache") if folder.is_dir() for t in sweep_stale(folder)]


def _verify(out: Path) -> int:
    if not out.is_dir():
        print(f"render_dataset.py: --out {out}: no such folder (nothing to verify)", file=sys.stderr)
        return 2
    files = sorted(out.glob("*.h5"))
    bad = [p for f in files for p in verify_file(f)]
    for folder in (out, out / ".cache"):
        for t, state in temporaries(folder) if folder.is_dir() else []:
            if state == "stale":
                bad.append(f"{t}: a stale temporary file of an interrupted render: delete it (a re-run sweeps it)")
            else:
                print(f"{t}: being written ({'by a live process here' if state == 'live' else 'by another host?'})")
    for p in bad:
        print(p)
    print(f"verified {len(files)} files: {'all good' if not bad else f'{len(bad)} problems'}")
    return 1 if bad else 0


@command
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", help="benchmark root (v1/scans, connectivity, splits.json or R2R/)")
    ap.add_argument("--split", default="train")
    ap.add_argument("--out", required=True)
    ap.add_argument("--headings", type=arg.headings, default=12)
    ap.add_argument("--elevations", type=arg.elevations, default=(-30.0, 0.0, 30.0),
                    help="degrees, ascending, comma-separated, each strictly between -90 and 90")
    ap.add_argument("--width", type=arg.image_size, default=224, help=f"pixels (1 .. {arg.MAX_IMAGE_SIZE})")
    ap.add_argument("--height", type=arg.image_size, default=224, help=f"pixels (1 .. {arg.MAX_IMAGE_SIZE})")
    ap.add_argument("--vfov", type=arg.vfov, default=60.0)
    ap.add_argument("--limit", type=arg.limit, help="the first K viewpoints of each scan (K >= 1; default: all)")
    ap.add_argument("--workers", type=arg.positive_int, default=1)
    ap.add_argument("--shard", help="i/n: this machine's share of the scans")
    ap.add_argument("--labels", choices=("mesh", "accumulate"), default="mesh",
                    help="occupancy and boxes from the scene mesh (default) or by the paper's point accumulation "
                         "of the rendered depth (§3.4); recorded in every file")
    ap.add_argument("--mesh", choices=("segmentation", "textured"), default="segmentation",
                    help="colour pictures of the segmentation PLY's vertex colours (default) or of the scan's "
                         "textured matterport_mesh/; depth and classes always of the segmentation mesh")
    ap.add_argument("--overwrite", action="store_true",
                    help="re-render files made with other settings or from other scene files, and write over files "
                         "or a folder of another kind (default: refuse)")
    ap.add_argument("--verify", action="store_true", help="check every file in --out and name the bad ones")
    argv = list(sys.argv[1:] if argv is None else argv)
    for i, a in enumerate(argv[:-1]):        # `--elevations -30,0,30`: argparse would read -30,0,30 as a flag
        if a == "--elevations":
            argv[i:i + 2] = [f"--elevations={argv[i + 1]}"]
            break
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.verify:
        return _verify(out)
    if not args.data:
        ap.error("--data is required unless --verify")
    data = Path(args.data)
    rig = CameraRig(args.headings, args.elevations, args.width, args.height, args.vfov)
    rank, world = parse_shard(args.shard)
    scans = split_scans(data, args.split)[rank::world]
    claim(out, "dataset", args.overwrite, lock=True, shard=(rank, world))      # shards of one render share the folder
    for t in _sweep(out):
        print(f"[render_dataset] removed {t.name}, left by a killed run")
    todo, skipped, mismatched = plan(data, scans, out, rig, args.limit, args.overwrite, args.labels, args.mesh)
    if mismatched and not args.overwrite:
        lines = "\n".join(f"  {p}: {'; '.join(d)}" for p, d in mismatched[:5])
        more = f"\n  ... and {len(mismatched) - 5} more" if len(mismatched) > 5 else ""
        raise DatasetError(f"{len(mismatched)} complete files in {out} were made from another request:\n{lines}{more}\n"
                           "render into another --out, or pass --overwrite to render them again (each old file "
                           "stays until its new one is complete)")
    print(f"[render_dataset] split {args.split}: {len(scans)} scans in shard {rank}/{world}, "
          f"{len(skipped)} already complete, {len(todo)} to render"
          + (f" ({len(mismatched)} of them made from another request: --overwrite)" if mismatched else ""))
    if not todo:
        return 0
    total = sum(len(v) for _, v in todo)
    vids_of = dict(todo)
    cuts = split_jobs(todo, args.workers)
    parts = {s: [part_path(out, s, k, cuts[s]) for k in range(cuts[s])] for s, _ in todo if cuts[s] > 1}
    jobs = [(data, s, out, rig, v[k::cuts[s]], args.labels, args.mesh, parts[s][k] if s in parts else None)
            for s, v in todo for k in range(cuts[s])]
    jobs.sort(key=lambda j: -len(j[4]))                 # the longest first: no big job starts last
    for s in parts:
        print(f"[render_dataset] {s}: {len(vids_of[s])} viewpoints in {cuts[s]} parts, merged when all are done")
    t0 = time.time()
    signal.signal(signal.SIGTERM, _exit_on_signal)
    try:
        with progress(total=total, desc="viewpoints", unit="vp") as bar:
            if args.workers <= 1:
                for job in jobs:
                    _render_one(job, progress=bar.update)
            else:
                ctx = mp.get_context("spawn")
                q = ctx.Queue()
                with ctx.Pool(args.workers, initializer=_worker_init, initargs=(q, os.getpid())) as pool:
                    res = pool.map_async(_render_one, jobs, chunksize=1)
                    while not res.ready():
                        try:
                            bar.update(q.get(timeout=0.5))
                        except queue.Empty:
                            pass
                    res.get()                  # re-raises a worker's error
                    while not q.empty():
                        bar.update(q.get())
                    pool.close()               # the workers end by themselves: the pool's exit would SIGTERM
                    pool.join()                # them, and one in its atexit clean-up printed a SystemExit
        for s, files in parts.items():
            merge_parts(files, out / f"{s}.h5", vids_of[s])
    except BaseException:
        for files in parts.values():           # this process's parts: never a finished scan's file
            for p in files:
                p.unlink(missing_ok=True)
        # the pool's workers have been ended (SIGTERM: each removes its own temporary); sweep what is left
        _sweep(out)
        done = sum(is_complete(out / f"{s}.h5") for s, _ in todo)
        print(f"[render_dataset] stopped: {done} of {len(todo)} scans finished; run the same command again to "
              "render the rest", file=sys.stderr)
        raise
    dt = time.time() - t0
    print(f"[render_dataset] {total} viewpoints in {dt:.1f} s ({total / dt:.2f} viewpoints/s) -> {out}")
    return 0


def cli() -> int:
    """The console command `ver-render`: main() with input errors as one line on stderr and exit code 2."""
    from ver_sim.cli import run
    from ver_sim.scene.errors import SceneFormatError

    try:
        return run(main)              # input errors and faults of the disk: one line, exit code 2
    except (SceneFormatError, DatasetError, ValueError, FileNotFoundError) as e:
        print(f"render_dataset.py: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(cli())
