"""The geometric baseline of the perception table: the occupancy a depth sensor at the viewpoint gives.

    python diagnostics/depth_baseline.py --data out/pdata40/val_unseen [--limit N] [--out baseline.json]
    python diagnostics/depth_baseline.py --data out/pdata40p/hold4 --colour-fit out/pdata40p/train36 [--bins 32]

For every viewpoint of a rendered dataset (scripts/render_dataset.py), the ground-truth depth of its views
is back-projected with their rendered classes and voxelised into each label grid with a majority vote
(ver_sim.fusion.surface_occupancy): visible surfaces only, no learning, no completion. It is scored against
the dataset's amodal labels with the perception metric (ver_model.perception_metrics.OccupancyMetric), so
its IoU and mIoU stand beside the learned VER's in RESULTS: what perfect depth and classes, without any
inference of the unseen, would score; on every cell (amodal) and on the cells the views observe
(ver_sim.fusion.visibility, computed from the views, so older datasets serve too).

--colour-fit: the classes come from the pixels' colours instead (diagnostics/diag_colour.py's rule, the majority class
of each RGB bin, fitted on another folder's views): an RGB-D pipeline with no 3D learning, which sees what the
learned VER's RGB-D input holds. Every hit pixel gets a class, the surfaces the scene leaves unlabelled too, so
nothing of the labels is read at the viewpoints scored.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

LEVELS = {"4x15x15": "0.8 m", "8x30x30": "0.4 m", "16x60x60": "0.2 m"}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="a folder of <scan>.h5 files")
    ap.add_argument("--limit", type=int, help="the first N viewpoints of each file")
    ap.add_argument("--out", help="write the figures as JSON here")
    ap.add_argument("--colour-fit", type=Path, help="class each pixel by its colour, with the rule of diag_colour.py "
                    "fitted on this folder's views (default: the rendered classes)")
    ap.add_argument("--bins", type=int, default=32, help="with --colour-fit: bins per RGB channel")
    ap.add_argument("--every", type=int, default=4, help="with --colour-fit: fit on every n-th viewpoint")
    args = ap.parse_args(argv)
    from ver_model.perception_metrics import OccupancyMetric
    from ver_sim.categories import CLASS_NAMES
    from ver_sim.dataset import DatasetError, open_h5
    from ver_sim.fusion import OBSERVED, surface_occupancy, view_points, visibility
    from ver_sim.geometry import GridSpec

    files = sorted(Path(args.data).glob("*.h5"))
    if not files:
        raise DatasetError(f"{args.data}: no .h5 dataset files (render them with scripts/render_dataset.py)")
    rule = None
    if args.colour_fit is not None:
        from ver_model import baselines

        rule = baselines.fit(baselines.views(args.colour_fit, args.every), args.bins)
    metrics = {k: OccupancyMetric() for k in LEVELS}
    seen = {k: OccupancyMetric() for k in LEVELS}          # observed cells only (computed from the views)
    n, t0 = 0, time.perf_counter()
    for path in files:
        with open_h5(path) as f:
            for vid in list(f.keys())[:args.limit]:
                g = f[vid]
                views = {k: g[k][()] for k in ("depth", "semantic", "intrinsic_cv", "extrinsic_cv")}
                if rule is not None:
                    views["semantic"] = rule[baselines.bin_index(g["rgb"][()], args.bins)].astype(np.uint8)
                pts, cls = view_points(views)
                centre = np.asarray(g.attrs["position"], np.float64)
                for key, m in metrics.items():
                    d = g[f"occupancy/{key}"]
                    spec = GridSpec(tuple(d.attrs["lo"]), tuple(d.attrs["hi"]), tuple(int(x) for x in d.attrs["shape"]))
                    pred, gt = surface_occupancy(pts, cls, centre, spec), d[()]
                    m.add(pred, gt)
                    seen[key].add(pred, np.where(visibility(views, centre, spec) == OBSERVED, gt, 255))
                n += 1
    res = {"viewpoints": n, "seconds_per_viewpoint": round((time.perf_counter() - t0) / max(n, 1), 3),
           "classes": "rendered" if rule is None else f"colour rule, {args.bins}^3 bins, fitted on {args.colour_fit}"}
    for key, m in metrics.items():
        r, o = m.compute(), seen[key].compute()
        res[key] = {"iou": round(r["iou"], 2), "miou": round(r["miou"], 2),
                    "observed_iou": round(o["iou"], 2), "observed_miou": round(o["miou"], 2),
                    "per_class_iou": {CLASS_NAMES[i + 1]: None if x is None else round(x, 1)
                                      for i, x in enumerate(r["per_class_iou"])}}
    print(f"depth-sensor occupancy of {n} viewpoints of {args.data}, classes: {res['classes']}:")
    print("| level | IoU | mIoU | IoU, observed cells | mIoU, observed cells |\n|---|---|---|---|---|")
    for key, name in LEVELS.items():
        r = res[key]
        print(f"| {name} ({key}) | {r['iou']:.2f} | {r['miou']:.2f} | {r['observed_iou']:.2f} | {r['observed_miou']:.2f} |")
    print("per class at 0.4 m:", ", ".join(f"{c} {v}" for c, v in res["8x30x30"]["per_class_iou"].items() if v is not None))
    if args.out:
        from ver_sim.io import atomic_write_json

        atomic_write_json(args.out, res, indent=1)
    return res


if __name__ == "__main__":
    from ver_sim.cli import run

    run(main)
