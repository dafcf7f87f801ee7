"""Where to call a cell occupied: the volume's IoU and mIoU at every level when it is read in two stages, occupied
where p_occ = 1 - p_empty > P and then the most likely occupied class, for a list of P, beside the model's own
decision (the argmax of the softmax, or, for a model trained with model.occupancy_split, p_occ > 0.5 or the P its
checkpoint carries). One forward pass per viewpoint serves every P. A diagnostic for choosing
`eval_perception.py --occupied-above` on held-out training houses (never on val_unseen): IoU over the occupied cells rewards calling an uncertain cell occupied, and a focal loss leaves
p_occ under-confident, so 0.5 need not be the best reading.

    python benchmarks/diag_threshold.py --ckpt out/runsF422/perception/checkpoint.pt --data out/pdata40p/hold4 \\
        [--thresholds 0.2,0.3,0.4,0.5] [--limit N] [--out F.json] [--save-best F.pt [--level 1]]

--save-best (a model trained with model.occupancy_split) writes a copy of the checkpoint that carries the P with the
best mIoU at --level (0 = coarsest; default the middle level, 0.4 m), with the data it was chosen on; evaluate,
eval_perception.py and the viewer then read that model at it (an explicit --occupied-above still wins).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ver_model.data import PerceptionDataset, collate, to_device  # noqa: E402
from ver_model.perception import load_perception  # noqa: E402
from ver_model.perception_metrics import OccupancyMetric  # noqa: E402
from ver_model.train import checkpoint  # noqa: E402
from ver_sim.io import atomic_write_json  # noqa: E402


def sweep(model, dataset, thresholds, limit=None, device="cpu") -> dict:
    """{reading: {level key: OccupancyMetric.compute()}} for "own" and each threshold."""
    model.eval()
    dev = torch.device(device)
    keys = ["x".join(str(v) for v in shape) for shape in model.shapes]
    readings = {"own": None, **{f"{t:g}": t for t in thresholds}}
    metrics = {r: [OccupancyMetric() for _ in keys] for r in readings}
    n = len(dataset) if limit is None else min(limit, len(dataset))
    with torch.no_grad():
        for i in tqdm(range(n), desc="threshold sweep", unit="vp"):
            b = to_device(collate([dataset[i]]), dev)
            out = model(b)
            for lvl in range(len(keys)):
                logits, gt = out["occupancy"][lvl], b["occupancy"][lvl][0].cpu().numpy()
                for r, t in readings.items():                  # t None: the model's own decision
                    metrics[r][lvl].add(model.classes(logits, t)[0].cpu().numpy(), gt)
    return {r: {k: m.compute() for k, m in zip(keys, ms)} for r, ms in metrics.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--thresholds", default="0.2,0.3,0.4,0.5")
    ap.add_argument("--limit", type=int)
    ap.add_argument("--out", help="write the sweep as JSON")
    ap.add_argument("--save-best", metavar="CKPT", help="write a copy of the checkpoint that carries the best P")
    ap.add_argument("--level", type=int, default=None, help="the level --save-best chooses at (default: the middle)")
    args = ap.parse_args(argv)
    try:
        thresholds = [float(t) for t in args.thresholds.split(",")]
    except ValueError:
        ap.error(f"--thresholds: expected numbers separated by commas, got {args.thresholds!r}")
    if not all(0 < t < 1 for t in thresholds):
        ap.error(f"--thresholds must lie strictly between 0 and 1, got {args.thresholds}")
    if args.save_best and Path(args.save_best).resolve() == Path(args.ckpt).resolve():
        ap.error("--save-best must name a new file, not the checkpoint read (training resumes from that one)")
    try:
        model = load_perception(args.ckpt)
    except checkpoint.CheckpointError as e:
        ap.error(str(e))
    if args.save_best and not model.cfg.model.occupancy_split:
        ap.error(f"--save-best: {args.ckpt} was not trained with model.occupancy_split; such a model is read at "
                 "its argmax (pass --occupied-above to eval_perception.py to read it otherwise)")
    n_levels = len(model.shapes)
    level = n_levels // 2 if args.level is None else args.level
    if not 0 <= level < n_levels:
        ap.error(f"--level must lie in 0 ... {n_levels - 1} for this model, got {level}")
    res = sweep(model, PerceptionDataset(args.data, model.cfg.model, args.limit), thresholds)
    keys = list(next(iter(res.values())))
    print("| reading | " + " | ".join(f"IoU / mIoU {k}" for k in keys) + " |")
    print("|---|" + "---|" * len(keys))
    for r, levels in res.items():
        name = "own decision" if r == "own" else f"p_occ > {r}"
        print(f"| {name} | " + " | ".join(f"{m['iou']:.2f} / {m['miou']:.2f}" for m in levels.values()) + " |")
    if args.out:
        atomic_write_json(args.out, {"ckpt": args.ckpt, "data": args.data, "sweep": res})
    if args.save_best:
        key = keys[level]
        best = max(thresholds, key=lambda t: res[f"{t:g}"][key]["miou"])      # the first of any tie
        miou = res[f"{best:g}"][key]["miou"]
        save_readout(args.ckpt, args.save_best, {"occupied_above": float(best), "chosen_on": str(args.data),
                                                 "level": key, "miou": miou})
        print(f"wrote {args.save_best}: read at p_occ > {best:g} (mIoU {miou:.2f} at {key} on {args.data})")
    return res


def save_readout(src, dst, readout: dict) -> None:
    """A copy of checkpoint `src` at `dst` (written atomically) carrying `readout`; `src` is not touched."""
    ck = checkpoint.load(src, "perception")
    ck.pop("format")
    checkpoint.save(dst, **{**ck, "readout": readout})


if __name__ == "__main__":
    main()
