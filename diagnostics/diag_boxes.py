"""Where the box head's boxes go wrong: for every ground-truth box, the query box that overlaps it best (whatever
its score), and how far off its centre, sizes and yaw are. A diagnostic of the detection head, not a metric.

    python diagnostics/diag_boxes.py --ckpt RUN/checkpoint.pt --data out/pdata40p/hold4 [--limit 60]

Prints, over the ground-truth boxes: the median IoU of the best query box and the share above 0.25; for that box the
median centre error (m, horizontal and vertical), the median |log| size ratio of each side, the median yaw error
(deg, boxes being symmetric under a half turn); and the median distance from a box's centre to the nearest query
reference point the head started from (det_refs) and to the nearest final box centre. Then, of the boxes localised
(best IoU > 0.25), the share whose best query box names the right class (the top class of its score), and with
`model.det_seeds=heatmap` the share of all boxes that hold a seed of their own class.
"""
from __future__ import annotations

import argparse

import numpy as np
import torch

from ver_model.data import PerceptionDataset, collate
from ver_model.diagnostics import box_errors
from ver_model.perception import load_perception


@torch.no_grad()
def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--limit", type=int, default=60, help="viewpoints, evenly spaced over the dataset")
    args = ap.parse_args(argv)
    if args.limit < 1:
        raise SystemExit(f"error: --limit must be at least 1, got {args.limit}")
    model = load_perception(args.ckpt)
    ds = PerceptionDataset(args.data, model.cfg.model)
    lo, hi = np.array(model.cfg.model.lo), np.array(model.cfg.model.hi)
    rows = []
    for i in np.linspace(0, len(ds) - 1, min(args.limit, len(ds))).astype(int):
        item = ds[int(i)]
        out = model(collate([item]))
        q = out["det_boxes"][0].float().numpy()
        gt = item["boxes"].numpy()
        if not len(gt):
            continue
        refs = lo + out["det_refs"][0].float().numpy() * (hi - lo) if "det_refs" in out else None
        seed_cls = out["det_seed_classes"][0].numpy() if "det_seed_classes" in out else None
        rows += box_errors(q, gt, refs, out["det_logits"][0].argmax(-1).numpy(), item["box_classes"].numpy(), seed_cls)
    if not rows:
        raise SystemExit(f"error: the {min(args.limit, len(ds))} viewpoints read from {args.data} hold no ground-truth box")
    r = np.array(rows)
    med = np.nanmedian(r, 0)
    loc = r[:, 0] > 0.25
    res = {"boxes": len(r), "iou_median": med[0], "iou>0.25 %": 100 * float(loc.mean()),
           "centre_xy_m": med[1], "centre_z_m": med[2], "log_size_dx": med[3], "log_size_dy": med[4],
           "log_size_dz": med[5], "yaw_deg": med[6], "nearest_ref_m": med[7], "nearest_centre_m": med[8],
           "localised_class_right %": 100 * float(r[loc, 9].mean()) if loc.any() else float("nan"),
           "seed_of_own_class %": 100 * float(np.nanmean(r[:, 10])) if not np.isnan(r[:, 10]).all() else float("nan")}
    print(f"{args.ckpt}: " + ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in res.items()))
    return res


if __name__ == "__main__":
    main()
