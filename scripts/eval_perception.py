"""Evaluate a trained perception checkpoint, or export its VER features for the navigation agent.

    python scripts/eval_perception.py --ckpt runs/small/checkpoint.pt --data DATASET --out OUT
        -> OUT/perception_metrics.json and .md: IoU and mIoU per level, mAP and mAR at IoU 0.5, layout 3D IoU
    python scripts/eval_perception.py --ckpt C --data DATASET --out FEATURES --export-features [--level 0]
        -> FEATURES/<scan>.h5 with one VER (C, Z, Y, X) per viewpoint (the env's `features` mode reads it)
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import h5py
import numpy as np
import torch
from tqdm import tqdm

from ver_model.data import PerceptionDataset, collate
from ver_model.perception import load_perception
from ver_model.train import checkpoint
from ver_model.train.perception import evaluate
from ver_sim.dataset import DatasetError
from ver_sim.io import atomic_path, atomic_write_json, atomic_write_text


def table(res: dict, name: str) -> str:
    lines = ["| model | level | IoU | mIoU |", "|---|---|---|---|"]
    for key, m in res["levels"].items():
        lines.append(f"| {name} | {key} | {m['iou']:.2f} | {m['miou']:.2f} |")
    lines += ["", "| model | mAP@0.5 | mAR@0.5 | layout 3D IoU |", "|---|---|---|---|",
              f"| {name} | {res['map']:.2f} | {res['mar']:.2f} | {res['layout_iou']:.2f} |"]
    return "\n".join(lines) + "\n"


@torch.no_grad()
def export_features(model, dataset, out: Path, level: int) -> int:
    out.mkdir(parents=True, exist_ok=True)
    by_file: dict[Path, list[int]] = {}
    for i, (f, _) in enumerate(dataset.items):
        by_file.setdefault(f, []).append(i)
    n = 0
    for f, idx in by_file.items():
        with atomic_path(out / f.name) as tmp:
            with h5py.File(tmp, "w") as h:
                h.attrs["level"] = level
                for i in tqdm(idx, desc=f"features {f.stem}", unit="vp"):
                    item = dataset[i]
                    b = collate([item])
                    vol = model.encode(b["rgb"], b["intrinsic_cv"], b["extrinsic_cv"], b["position"], max_level=level)[level][0]
                    h.create_dataset(dataset.items[i][1], data=vol.numpy().astype(np.float32))
                    n += 1
    return n


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--limit", type=int)
    ap.add_argument("--name", default=None, help="the row name in the table (default: the config name)")
    ap.add_argument("--export-features", action="store_true")
    ap.add_argument("--level", type=int, default=0, help="which encoder level to export (0 = the query grid)")
    args = ap.parse_args(argv)
    try:
        model = load_perception(args.ckpt)
        dataset = PerceptionDataset(args.data, model.cfg.model, args.limit)
    except (checkpoint.CheckpointError, DatasetError) as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2)
    out = Path(args.out)
    if args.export_features:
        n = export_features(model, dataset, out, args.level)
        print(f"exported {n} VER features (level {args.level}) to {out}")
        return {"exported": n}
    res = evaluate(model, dataset)
    name = args.name or model.cfg.name
    atomic_write_json(out / "perception_metrics.json", res, indent=1)
    atomic_write_text(out / "perception_metrics.md", table(res, name))
    print(table(res, name))
    return res


if __name__ == "__main__":
    main()
