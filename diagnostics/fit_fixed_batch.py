"""Can the perception model fit a fixed batch? Losses, layouts and per-class IoU on the batch it trains on.

    python diagnostics/fit_fixed_batch.py --data out/pdata40c/train [--items 10,500] [--steps 200] [--every 50]
        [--config small] [key=value ...]      (e.g. model.depth_input=true model.box_head=dense)

A capacity and optimisation check, not a result: the model trains on the same few viewpoints (AdamW at the
config's lr, no schedule, no class-frequency weights) and is measured on them. A head that gives the same output
for every viewpoint, or a level that cannot fit two viewpoints, shows here within minutes (docs/notebook/RESULTS.md,
"The released code's box head" and "Why objects are not learned"). The boxes line says whether the detection head
can fit the batch's boxes at all (RESULTS, "Head + lift with a milder ENet weighting").
"""
from __future__ import annotations

import argparse
import sys
import time

import torch

from ver_model.config import load_config
from ver_model.data import PerceptionDataset, collate
from ver_model.diagnostics import per_class_iou
from ver_model.perception import VERPerception
from ver_sim.categories import CLASS_NAMES


def report_boxes(out: dict, batch: dict) -> None:
    """Detection on the batch: mAP@0.25 of the kept detections, and the share of ground-truth boxes that some
    query's box overlaps at IoU > 0.25 whatever its score (can the box regression fit these boxes at all?)."""
    from ver_model.perception_metrics import DetectionMetric, boxes_localised
    from ver_model.train.perception import decode_detections

    m, hit, n = DetectionMetric(0.25), 0, 0
    for b, (tcls, tbox) in enumerate(batch["targets"]):
        pb, pc, ps = decode_detections(out["det_logits"][b], out["det_boxes"][b])
        m.add(b, pb, pc, ps, tbox.numpy(), tcls.numpy())
        hit += boxes_localised(out["det_boxes"][b].float().numpy(), tbox.numpy())
        n += len(tbox)
    r = m.compute()
    print(f"  boxes: {n} in the batch, {100 * hit / max(n, 1):.0f}% localised by some query (IoU > 0.25), "
          f"mAP@0.25 {r['map']:.1f}, mAR@0.25 {r['mar']:.1f}", flush=True)


def report(model, batch, step: int, parts: dict, t0: float) -> None:
    with torch.no_grad():
        model.eval()
        out = model(batch)
        model.train()
    print(f"step {step} ({time.time() - t0:.0f} s): " + ", ".join(f"{k} {v:.3f}" for k, v in parts.items()), flush=True)
    lay = out["layout"]
    spread = float((lay[:, None, :6] - lay[None, :, :6]).abs().amax()) if len(lay) > 1 else 0.0
    print(f"  layouts (cx cy cz dx dy dz): {[[round(float(x), 2) for x in row[:6]] for row in lay]}, "
          f"largest difference between the items {spread:.3f}", flush=True)
    for logits, target in zip(out["occupancy"], batch["occupancy"]):
        iou = per_class_iou(logits, target)
        text = ", ".join(f"{k} {v:.1f}" for k, v in iou.items())
        print(f"  {'x'.join(map(str, target.shape[1:]))}: {text}", flush=True)
    report_boxes(out, batch)
    if "image_semantic" in out:                       # model.image_semantic: the 2D head's per-pixel IoU on the batch
        from ver_model.heads.image_semantic import pixel_confusion
        from ver_model.train.perception import pixel_iou

        res = pixel_iou(pixel_confusion(out["image_semantic"], batch["semantic"]).numpy())
        text = ", ".join(f"{CLASS_NAMES[k + 1]} {v:.1f}" for k, v in enumerate(res["per_class_iou"]) if v is not None)
        print(f"  2D pixels: accuracy {res['pixel_acc']:.1f}, mIoU {res['miou']:.1f}: {text}", flush=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="a rendered dataset folder (scripts/render_dataset.py)")
    ap.add_argument("--items", default="10,500", help="the dataset items of the batch, comma-separated")
    ap.add_argument("--config", default="small")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--every", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("overrides", nargs="*", help="key=value config overrides")
    args = ap.parse_args(argv)
    torch.manual_seed(args.seed)
    cfg = load_config(args.config, args.overrides)
    ds = PerceptionDataset(args.data, cfg.model)
    items = [int(i) for i in args.items.split(",")]
    bad = [i for i in items if not 0 <= i < len(ds)]
    if bad:
        sys.exit(f"--items {args.items}: {bad} outside the {len(ds)} items of {args.data}")
    batch = collate([ds[i] for i in items])
    model = VERPerception(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
    print(f"{cfg.name} {' '.join(args.overrides)}: items {batch['ids']}", flush=True)
    t0 = time.time()
    for step in range(args.steps + 1):
        loss, parts = model.loss(model(batch), batch)
        if step % args.every == 0 or step == args.steps:
            report(model, batch, step, parts, t0)
        if step == args.steps:
            break
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()


if __name__ == "__main__":
    main()
