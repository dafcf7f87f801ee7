"""Export a views cache, the 2D features the views agent reads: one (V, C) array per viewpoint of a rendered dataset.

    python scripts/export_views.py --data DATASET --out FEATURES --ckpt PERCEPTION_CKPT
        -> FEATURES/<scan>.h5: the perception backbone's feature map of each of the V rendered views, average-pooled
           (the weights that make that checkpoint's VER), kind "views"
    python scripts/export_views.py --data DATASET --out FEATURES --oracle
        -> FEATURES/<scan>.h5: each view's share of pixels in each of the 17 classes of its rendered segmentation,
           kind "views_oracle" (the 2D counterpart of the oracle VER)

Every file records its kind, the views' world headings and elevations (radians, the dataset's rig) and, for an
export, the perception checkpoint's digest and path (ver_model/views.py). The views are all those the dataset
rendered (36 for the simulator's rig), whatever heading stride the perception model trained on: its backbone reads
one view at a time. `train_nav.py --features FEATURES` then trains a views agent; an agent of the VER refuses the
cache by its kind. An export into a folder of another source's features is refused.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import h5py
import numpy as np

from ver_sim import cli as arg
from ver_sim.dataset import DatasetError, feature_file_record, open_h5, recorded_rig, source_of
from ver_sim.io import atomic_path, atomic_write_json, ensure_space
from ver_sim.outputs import add_overwrite_flag, claim, command
from ver_sim.progress import progress
from ver_sim.scene.errors import InputError


def dataset_files(data: Path) -> list[Path]:
    """The complete dataset files of a folder, each with a recorded rig; an incomplete one is named."""
    files = sorted(data.glob("*.h5"))
    if not files:
        raise DatasetError(f"{data}: no .h5 dataset files (render them with scripts/render_dataset.py)")
    for f in files:
        with open_h5(f) as h:
            if not h.attrs.get("complete", False):
                raise DatasetError(f"{f}: incomplete (no completion mark): rerun scripts/render_dataset.py")
            if recorded_rig(h) is None:
                raise DatasetError(f"{f}: records no camera rig (attribute config.rig): render it again with "
                                   "scripts/render_dataset.py")
    return files


def check_folder(out: Path, given: dict) -> None:
    """Refuse an export into a folder whose feature files come from another source (kind or checkpoint)."""
    from ver_model.provenance import describe, source_mismatch

    for p in sorted(out.glob("*.h5")) if out.is_dir() else []:
        try:
            src = source_of(feature_file_record(p))
        except DatasetError:
            continue
        why = source_mismatch(src, given) if src.get("kind") else "kind unknown (not a views cache)"
        if why:
            raise InputError(f"{out}: holds features of {describe(src)} ({p.name}), and this export writes "
                             f"{describe(given)} ({why}): export into another folder (or delete those files)")


def export_views(files: list[Path], out: Path, attrs: dict, per_viewpoint, limit: int | None = None) -> dict:
    """OUT/<scan>.h5 for every dataset file, one per_viewpoint(group) (V, C) array a viewpoint, `attrs` and the
    rig's view directions on every file, each written to a temporary name and renamed. -> counts and shape."""
    from ver_model.views import VIEWS_VERSION, rig_angles

    out.mkdir(parents=True, exist_ok=True)
    n, shape = 0, None
    for f in files:
        with open_h5(f) as h:
            heads, elevs = rig_angles(recorded_rig(h))
            vids = sorted(h.keys())[:limit] if limit else sorted(h.keys())
            with atomic_path(out / f.name) as tmp:
                with h5py.File(tmp, "w") as o:
                    for k, v in {**attrs, "views_version": VIEWS_VERSION}.items():
                        o.attrs[k] = v
                    o.attrs["view_headings"] = heads.astype(np.float64)
                    o.attrs["view_elevations"] = elevs.astype(np.float64)
                    for vid in progress(vids, desc=f"views {f.stem}", unit="vp"):
                        arr = per_viewpoint(f, h[vid])
                        if arr.shape[0] != len(heads):
                            raise DatasetError(f"{f}: viewpoint {vid} has {arr.shape[0]} views, its rig {len(heads)}")
                        if shape is not None and arr.shape != shape:
                            raise DatasetError(f"{f}: viewpoint {vid} gives features of {arr.shape}, the others "
                                               f"{shape}: a views cache holds one rig")
                        shape = arr.shape
                        ensure_space(tmp, arr.nbytes + (8 << 10) * (len(o) + 1))
                        o.create_dataset(vid, data=arr)
                        n += 1
    return {"exported": n, "shape": list(shape or ()), "files": len(files)}


@command
def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="a rendered dataset folder (scripts/render_dataset.py)")
    ap.add_argument("--out", required=True)
    add_overwrite_flag(ap)
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--ckpt", help="a perception checkpoint: its backbone's pooled feature of every view")
    src.add_argument("--oracle", action="store_true", help="each view's class shares of its rendered segmentation")
    ap.add_argument("--limit", type=arg.limit, help="the first N viewpoints of each file only (default: all)")
    ap.add_argument("--device", default="auto", help="auto, cpu or cuda[:i]")
    args = ap.parse_args(argv)
    if not (args.ckpt or args.oracle):
        ap.error("give --ckpt PERCEPTION_CKPT (the backbone's features of every view) or --oracle (their classes)")
    from ver_model.train import checkpoint
    from ver_sim.categories import NUM_CLASSES

    data, out = Path(args.data), Path(args.out)
    try:
        files = dataset_files(data)
        if args.oracle:
            from ver_model.views import class_shares

            attrs = {"kind": "views_oracle"}
            per_viewpoint = lambda f, g: class_shares(g["semantic"][()], NUM_CLASSES)   # noqa: E731
        else:
            import torch

            from ver_model.perception import load_perception
            from ver_model.provenance import perception_digest
            from ver_model.train.device import resolve_device
            from ver_model.views import pooled_view_features

            dev = resolve_device(args.device)
            model = load_perception(args.ckpt).to(dev).eval()
            attrs = {"kind": "views", "perception_digest": perception_digest(model), "perception_ckpt": str(args.ckpt)}
            depth = bool(model.cfg.model.depth_input)

            def per_viewpoint(f, g):
                if "rgb" not in g or (depth and "depth" not in g):
                    raise DatasetError(f"{f}: viewpoint {g.name.strip('/')} lacks rgb{' or depth' if depth else ''}: "
                                       "render it again with scripts/render_dataset.py")
                with torch.no_grad():
                    return pooled_view_features(model, g["rgb"][()], g["depth"][()] if depth else None, dev)
        check_folder(out, attrs)
        claim(out, "features", args.overwrite, lock=True)
        res = export_views(files, out, attrs, per_viewpoint, args.limit)
    except (checkpoint.CheckpointError, DatasetError) as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2)
    atomic_write_json(out / "export.json", {**res, **attrs, "data": str(data)})
    print(f"exported the {attrs['kind']} of {res['exported']} viewpoints ({'x'.join(map(str, res['shape']))}) to "
          f"{out}")
    print(json.dumps(res))
    return res


def cli() -> None:
    """The console command `ver-export-views`: main() with input errors as one line and exit code 2."""
    from ver_sim.cli import run

    run(main)


if __name__ == "__main__":
    cli()
