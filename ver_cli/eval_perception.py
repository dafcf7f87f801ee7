"""Evaluate a trained perception checkpoint, or export its VER features for the navigation agent.

    python scripts/eval_perception.py --ckpt runs/small/checkpoint.pt --data DATASET --out OUT [--zero-images]
        -> OUT/perception_metrics.json and .md: IoU, mIoU and per-class IoU per level, mAP and mAR at IoU
           0.25 and 0.5, layout 3D IoU; with --zero-images also the same model with every view's images
           zeroed, in the same table (does the model read its images?)
    python scripts/eval_perception.py --ckpt C --data DATASET --out FEATURES --export-features [--level 0]
        -> FEATURES/<scan>.h5 with one VER (C, Z, Y, X) per viewpoint (the env's `features` mode reads it),
           and the share of their variance that differs between viewpoints; every file (and export.json) records
           the checkpoint's weight digest and path, the level, channels and grid (ver_model.provenance), and an
           export into a folder of another checkpoint's or level's features is refused
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import h5py
import numpy as np
import torch

from ver_model.data import PerceptionDataset, collate
from ver_model.perception import load_perception
from ver_model.train import checkpoint
from ver_model.train.perception import evaluate
from ver_sim import cli as arg
from ver_sim.dataset import DatasetError
from ver_sim.io import atomic_path, atomic_write_json, atomic_write_text, ensure_space
from ver_sim.outputs import add_overwrite_flag, claim, command
from ver_sim.progress import progress
from ver_sim.scene.errors import InputError


def _per_class(ious) -> str:
    """Per-class IoUs as table cells, '-' where a class is neither labelled nor predicted."""
    return " | ".join("-" if v is None else f"{v:.1f}" for v in ious)


def table(results: dict[str, dict]) -> str:
    """One markdown document: IoU / mIoU per level, per-class IoU per level, detection and layout;
    a row per evaluated variant (the model, the model with its images zeroed)."""
    from ver_sim.categories import CLASS_NAMES, EMPTY, WALL_ID

    first = next(iter(results.values()))
    lines = ["| model | level | IoU | mIoU |", "|---|---|---|---|"]
    for name, res in results.items():
        for key, m in res["levels"].items():
            lines.append(f"| {name} | {key} | {m['iou']:.2f} | {m['miou']:.2f} |")
    if any(res.get("levels_observed") for res in results.values()):
        lines += ["", "Observed cells only (the views reach them: the Occ3D convention) and the cells no view reaches "
                  "(what the model completes); the table above is amodal, every cell:", "",
                  "| model | level | cells | IoU | mIoU | wall IoU | labelled cells called empty |", "|---|---|---|---|---|---|---|"]
        for name, res in results.items():
            for part in ("levels_observed", "levels_unobserved"):
                for key, m in res.get(part, {}).items():
                    empty = ""
                    if "confusion" in m:
                        conf = np.asarray(m["confusion"], dtype=np.float64)
                        empty = f"{100 * conf[1:, EMPTY].sum() / max(conf[1:].sum(), 1):.1f}%"
                    wall = m["per_class_iou"][WALL_ID - 1]
                    lines.append(f"| {name} | {key} | {'observed' if part == 'levels_observed' else 'not observed'} | "
                                 f"{m['iou']:.2f} | {m['miou']:.2f} | {'-' if wall is None else f'{wall:.1f}'} | {empty} |")
    names = CLASS_NAMES[1:]
    lines += ["", "Per-class IoU (%):", "", "| model | level | " + " | ".join(names) + " |",
              "|---|---|" + "---|" * len(names)]
    for name, res in results.items():
        for key, m in res["levels"].items():
            lines.append(f"| {name} | {key} | {_per_class(m['per_class_iou'])} |")
    if any("confusion" in m for res in results.values() for m in res["levels"].values()):
        lines += ["", "Where each class's labelled cells go (% of its cells; the volume's classes as evaluated above):", "",
                  "| model | level | class | cells | named right | empty | wall | the most common other class |",
                  "|---|---|---|---|---|---|---|---|"]
        for name, res in results.items():
            for key, m in res["levels"].items():
                if "confusion" not in m:
                    continue
                conf = np.asarray(m["confusion"], dtype=np.float64)
                for k in range(1, conf.shape[0]):
                    row = conf[k]
                    if row.sum() == 0:
                        continue
                    share = 100 * row / row.sum()
                    rest = share.copy()
                    rest[[EMPTY, WALL_ID, k]] = -1
                    o = int(rest.argmax())
                    lines.append(f"| {name} | {key} | {CLASS_NAMES[k]} | {int(row.sum())} | {share[k]:.1f} | {share[EMPTY]:.1f} | "
                                 f"{share[WALL_ID]:.1f} | {CLASS_NAMES[o]} {share[o]:.1f} |")
    lines += ["", "| model | mAP@0.25 | mAR@0.25 | mAP@0.5 | mAR@0.5 | layout 3D IoU | detections kept / boxes per "
              "viewpoint | boxes some query localises (IoU > 0.25) | boxes a query starts in |",
              "|---|---|---|---|---|---|---|---|---|"]
    for name, res in results.items():
        lines.append(f"| {name} | {res['map@0.25']:.2f} | {res['mar@0.25']:.2f} | {res['map@0.5']:.2f} | "
                     f"{res['mar@0.5']:.2f} | {res['layout_iou']:.2f} | {res['det_kept_per_viewpoint']:.1f} / "
                     f"{res['det_gt_per_viewpoint']:.1f} | {res['det_localised@0.25']:.1f}% | "
                     f"{'-' if res['det_seeded'] is None else format(res['det_seeded'], '.1f') + '%'} |")
    if any(res.get("det_protocols") for res in results.values()):
        lines += ["", "Detection under each protocol (how query boxes become scored detections; the first is the "
                  "table above):", "", "| model | protocol | mAP@0.25 | mAR@0.25 | mAP@0.5 | mAR@0.5 | "
                  "detections per viewpoint |", "|---|---|---|---|---|---|---|"]
        for name, res in results.items():
            for proto, m in res.get("det_protocols", {}).items():
                lines.append(f"| {name} | {proto} | {m['map@0.25']:.2f} | {m['mar@0.25']:.2f} | {m['map@0.5']:.2f} | "
                             f"{m['mar@0.5']:.2f} | {m['kept_per_viewpoint']:.1f} |")
    if any("image_semantic" in res for res in results.values()):
        lines += ["", "The 2D semantic head (model.image_semantic), per-pixel IoU (%) over the labelled pixels:", "",
                  "| model | pixel acc. | mIoU | " + " | ".join(names) + " |", "|---|---|---|" + "---|" * len(names)]
        for name, res in results.items():
            if "image_semantic" in res:
                m = res["image_semantic"]
                lines.append(f"| {name} | {m['pixel_acc']:.1f} | {m['miou']:.2f} | {_per_class(m['per_class_iou'])} |")
    if any("lifted_2d" in res for res in results.values()):
        lines += ["", "The 2D head's classes voxelised by the views' depth (no 3D inference; a diagnostic), and the "
                  "volume's occupancy with those classes where a lifted surface falls in an occupied cell:", "",
                  "| model | level | lifted 2D: IoU | mIoU | volume + lifted classes: IoU | mIoU | " + " | ".join(names)
                  + " |", "|---|---|---|---|---|---|" + "---|" * len(names)]
        for name, res in results.items():
            for key, m in res.get("lifted_2d", {}).items():
                f = res["lifted_2d_fused"][key]
                lines.append(f"| {name} | {key} | {m['iou']:.2f} | {m['miou']:.2f} | {f['iou']:.2f} | {f['miou']:.2f} | "
                             f"{_per_class(f['per_class_iou'])} |")
    lines.append(f"\n{first['samples']} viewpoints.")
    return "\n".join(lines) + "\n"


@torch.no_grad()
def export_features(model, dataset, out: Path, level: int, device=None, attrs: dict | None = None) -> dict:
    """FEATURES/<scan>.h5, one (C, Z, Y, X) VER per viewpoint, with `attrs` (ver_model.provenance.export_attrs: the
    checkpoint's digest, the level, grid and channels) on every file; -> count and the viewpoint variance share."""
    from ver_model.data import to_device
    from ver_model.perception_metrics import viewpoint_variance_share

    out.mkdir(parents=True, exist_ok=True)
    dev = next(model.parameters()).device if device is None else device
    by_file: dict[Path, list[int]] = {}
    for i, (f, _) in enumerate(dataset.items):
        by_file.setdefault(f, []).append(i)
    n, sample = 0, []
    for f, idx in by_file.items():
        with atomic_path(out / f.name) as tmp:
            with h5py.File(tmp, "w") as h:
                h.attrs["level"] = level
                for k, v in (attrs or {}).items():
                    h.attrs[k] = v
                for i in progress(idx, desc=f"features {f.stem}", unit="vp"):
                    b = to_device(collate([dataset[i]]), dev)
                    vol = model.encode(b["rgb"], b["intrinsic_cv"], b["extrinsic_cv"], b["position"], max_level=level,
                                       depth=b.get("depth"))[level][0]
                    arr = vol.float().cpu().numpy().astype(np.float32)
                    ensure_space(tmp, arr.nbytes + (8 << 10) * (len(h) + 1))     # the array and HDF5's metadata
                    h.create_dataset(dataset.items[i][1], data=arr)
                    if len(sample) < 400:
                        sample.append(arr)
                    n += 1
    return {"exported": n, "viewpoint_variance_share": viewpoint_variance_share(np.stack(sample))}


@command
def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    add_overwrite_flag(ap)
    ap.add_argument("--limit", type=arg.limit, help="the first N viewpoints only (default: all)")
    ap.add_argument("--name", default=None, help="the row name in the table (default: the config name)")
    ap.add_argument("--export-features", action="store_true")
    ap.add_argument("--level", type=arg.non_negative_int, default=0,
                    help="which encoder level to export (0 = the query grid; the model's levels are 0 .. model.levels)")
    ap.add_argument("--zero-images", action="store_true", help="also evaluate with every view's images zeroed")
    ap.add_argument("--device", default="auto", help="auto, cpu or cuda[:i]")
    ap.add_argument("--amp", action="store_true", help="bf16 mixed precision on CUDA")
    ap.add_argument("--occupied-above", type=float, default=None, metavar="P",
                    help="read the volume in two stages: occupied where p_occ = 1 - p_empty > P, then the most likely "
                         "occupied class (default: the model's own decision, for a split model the P its checkpoint "
                         "carries, else 0.5; scripts/fit_threshold.py sweeps P and --save-best writes it)")
    args = ap.parse_args(argv)
    if args.occupied_above is not None and not 0 < args.occupied_above < 1:
        ap.error(f"--occupied-above must lie strictly between 0 and 1, got {args.occupied_above}")
    from ver_model.train.device import resolve_device

    try:
        dev = resolve_device(args.device)
        model = load_perception(args.ckpt).to(dev)
        if args.export_features and args.level >= len(model.shapes):
            have = ", ".join(f"{m} ({'x'.join(map(str, s))})" for m, s in enumerate(model.shapes))
            raise InputError(f"--level {args.level}: {args.ckpt} has the levels {have}; give one of them")
        dataset = PerceptionDataset(args.data, model.cfg.model, args.limit)
    except (checkpoint.CheckpointError, DatasetError) as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2)
    out = Path(args.out)
    claim(out, "features" if args.export_features else "perception evaluation", args.overwrite,
          lock=args.export_features)
    if args.export_features:
        from ver_model.provenance import check_export_folder, export_attrs

        attrs = export_attrs(model, args.ckpt, args.level)
        check_export_folder(out, attrs["perception_digest"], args.level, args.ckpt)
        res = export_features(model, dataset, out, args.level, dev, attrs)
        atomic_write_json(out / "export.json", {**res, **attrs, "ckpt": str(args.ckpt), "level": args.level})
        print(f"exported {res['exported']} VER features (level {args.level}) to {out}; "
              f"{100 * res['viewpoint_variance_share']:.1f}% of their variance differs between viewpoints")
        return res
    name = args.name or model.cfg.name
    kw = dict(device=dev, amp=args.amp, occupied_above=args.occupied_above)
    results = {name: evaluate(model, dataset, **kw)}
    if args.zero_images:
        results[f"{name}, images zeroed"] = evaluate(model, dataset, zero_images=True, **kw)
    for res in results.values():
        res["occupied_above"] = model.read_at(args.occupied_above)      # None: the argmax
    atomic_write_json(out / "perception_metrics.json", results if args.zero_images else results[name], indent=1)
    atomic_write_text(out / "perception_metrics.md", table(results))
    print(table(results))
    return results if args.zero_images else results[name]


def cli() -> None:
    """The console command `ver-eval-perception`: main() with input errors as one line and exit code 2."""
    from ver_sim.cli import run

    run(main)


if __name__ == "__main__":
    cli()
