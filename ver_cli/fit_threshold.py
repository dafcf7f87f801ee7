"""Where to call a cell occupied: the volume's IoU and mIoU at every level when it is read in two stages, occupied
where p_occ = 1 - p_empty > P and then the most likely occupied class, for a list of P, beside the model's own
decision (the argmax of the softmax, or, for a model trained with model.occupancy_split, p_occ > 0.5 or the P its
checkpoint carries). One forward pass per viewpoint serves every P. A diagnostic for choosing
`eval_perception.py --occupied-above` on held-out training houses (never on val_unseen): IoU over the occupied cells rewards calling an uncertain cell occupied, and a focal loss leaves
p_occ under-confident, so 0.5 need not be the best reading.

    python scripts/fit_threshold.py --ckpt out/runsF422/perception/checkpoint.pt --data out/pdata40p/hold4 \\
        [--thresholds 0.2,0.3,0.4,0.5] [--limit N] [--out F.json] [--save-best F.pt [--level 1]] [--per-class]
        [--class-adjust 0.25,0.5 --prior-data out/pdata40p/train36] [--by-visibility]

--save-best (a model trained with model.occupancy_split) writes a copy of the checkpoint that carries the P with the
best mIoU at --level (0 = coarsest; default the middle level, 0.4 m), with the data it was chosen on; evaluate,
eval_perception.py and the viewer then read that model at it (an explicit --occupied-above still wins).

--per-class fits one threshold per class (the threshold of a cell's most likely occupied class) at --level by
coordinate ascent over the --thresholds grid on the mIoU, from the best single P; it reports the fit on the whole
folder (in-sample) and cross-fitted (fitted on half the folder's houses, scored on the other half, both ways, the
confusions pooled), the figure to trust; with --save-best the copy carries the per-class thresholds.

--by-visibility (needs the folder's visibility masks) asks whether the cells no view reaches carry a signal that
the single P leaves under it: at --level, the AUROC of p_occ (labelled occupied against labelled empty) on the
observed cells, the occluded ones (in some view's frustum, behind its surface), the ones outside every view and the
two last together (unobserved); then the readout with one P for the observed cells and another for the unobserved
ones (ver_sim.fusion's masks: what the depth sensor's views give at run time, no label), each on the --thresholds
grid, in-sample and cross-fitted over the houses as --per-class does; and, at the single P, the mIoU of each part
alone, the amodal mIoU were either part's cells all called right (what each part holds back), and the mIoU either
part alone would need for an amodal 20 (issue 11's target) with the other unchanged.

--class-adjust adds, at each P, readings whose class among the occupied is the argmax of logit_k - tau log pi_k
(post-hoc logit adjustment, Menon et al., ICLR 2021; pi the occupied classes' shares in --prior-data's labels at
each level, counts + 1): a diagnostic of whether the class stage is biased towards the frequent classes (tau > 0
helps) or, after a class-weighted loss, towards the rare ones (tau < 0 helps). The occupancy decision is unchanged.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from ver_model.data import PerceptionDataset
from ver_model.perception import load_perception
from ver_model.threshold import class_priors, per_class_report, save_readout, sweep, visibility_report
from ver_model.train import checkpoint
from ver_sim import cli as arg
from ver_sim.categories import CLASS_NAMES
from ver_sim.io import atomic_write_json
from ver_sim.outputs import add_overwrite_flag, check_file, command


@command
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--thresholds", default="0.2,0.3,0.4,0.5")
    ap.add_argument("--limit", type=arg.limit, help="the first N viewpoints only (default: all)")
    ap.add_argument("--out", help="write the sweep as JSON")
    ap.add_argument("--save-best", metavar="CKPT", help="write a copy of the checkpoint that carries the best P")
    add_overwrite_flag(ap, "--out and --save-best")
    ap.add_argument("--level", type=arg.non_negative_int, default=None,
                    help="the level --save-best chooses at (default: the middle)")
    ap.add_argument("--per-class", action="store_true", help="fit one threshold per class at --level (see above)")
    ap.add_argument("--by-visibility", action="store_true",
                    help="AUROC per visibility state and one P for observed, another for unobserved cells (see above)")
    ap.add_argument("--class-adjust", help="taus of the logit-adjusted readings, separated by commas (see above)")
    ap.add_argument("--prior-data", help="the training folder whose labels give --class-adjust its class shares")
    args = ap.parse_args(argv)
    try:
        thresholds = [float(t) for t in args.thresholds.split(",")]
    except ValueError:
        ap.error(f"--thresholds: expected numbers separated by commas, got {args.thresholds!r}")
    if not all(0 < t < 1 for t in thresholds):
        ap.error(f"--thresholds must lie strictly between 0 and 1, got {args.thresholds}")
    if args.save_best and Path(args.save_best).resolve() == Path(args.ckpt).resolve():
        ap.error("--save-best must name a new file, not the checkpoint read (training resumes from that one)")
    for path, kind in ((args.out, "threshold sweep"), (args.save_best, "perception checkpoint")):
        if path:
            check_file(path, kind, args.overwrite)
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
    if args.per_class and not model.cfg.model.occupancy_split:
        ap.error(f"--per-class: {args.ckpt} was not trained with model.occupancy_split (it is read at its argmax)")
    taus, priors = (), None
    if args.class_adjust:
        try:
            taus = [float(a) for a in args.class_adjust.split(",")]
        except ValueError:
            ap.error(f"--class-adjust: expected numbers separated by commas, got {args.class_adjust!r}")
        if not args.prior_data:
            ap.error("--class-adjust needs --prior-data: the training folder whose labels give the class shares")
        priors = class_priors(PerceptionDataset(args.prior_data, model.cfg.model), n_levels)
    res = sweep(model, PerceptionDataset(args.data, model.cfg.model, args.limit), thresholds,
                keep_level=level if args.per_class or args.by_visibility else None, adjust=taus, priors=priors)
    kept = res.pop("kept", None)
    keys = list(next(iter(res.values())))
    print("| reading | " + " | ".join(f"IoU / mIoU {k}" for k in keys) + " |")
    print("|---|" + "---|" * len(keys))
    for r, levels in res.items():
        name = "own decision" if r == "own" else f"p_occ > {r}" if "tau" not in r else \
            f"p_occ > {r.split(',')[0]}, class logit - {r.split('=')[1]} log pi"
        print(f"| {name} | " + " | ".join(f"{m['iou']:.2f} / {m['miou']:.2f}" for m in levels.values()) + " |")
    key = keys[level]
    best = max(thresholds, key=lambda t: res[f"{t:g}"][key]["miou"])          # the first of any tie
    miou = res[f"{best:g}"][key]["miou"]
    per_class = None
    if args.by_visibility:
        if "vis" not in kept:
            ap.error(f"--by-visibility: {args.data} has no visibility/{key} masks on every viewpoint (render it with "
                     "a dataset format of version 2 or later: scripts/render_dataset.py writes them)")
        rep = res["by_visibility"] = visibility_report(kept, thresholds, best)
        print(f"AUROC of p_occ at {key}: " + ", ".join(f"{k} {'-' if v is None else f'{v:.3f}'}"
                                                        for k, v in rep["auroc"].items()))
        print(f"mIoU at {key}: single P {best:g} {rep['miou_single']:.2f}; observed P {rep['thresholds']['observed']:g}, "
              f"unobserved P {rep['thresholds']['unobserved']:g} in-sample {rep['miou_in_sample']:.2f}"
              + (f", cross-fitted {rep['miou_cross_fitted']:.2f} (fits {rep['cross_fits']})"
                 if "miou_cross_fitted" in rep else ""))
        print(f"mIoU at {key}, single P: observed cells {rep['miou_observed_alone']:.2f}, unobserved "
              f"{rep['miou_unobserved_alone']:.2f}; amodal were the observed cells right "
              f"{rep['miou_observed_perfect']:.2f}, were the unobserved right {rep['miou_unobserved_perfect']:.2f}")
        need = {k: "out of reach" if rep[f"{k}_needed"] is None else f"{rep[f'{k}_needed']:.2f}"
                for k in ("observed", "unobserved")}
        print(f"for an amodal mIoU of {rep['target']:g}, the other part unchanged: the observed cells would need "
              f"{need['observed']}, the unobserved {need['unobserved']} (part_needed)")
    if args.per_class:
        per_class = per_class_report(kept, sorted(thresholds), best)
        res["per_class"] = per_class
        moved = {CLASS_NAMES[c]: v for c, v in enumerate(per_class["thresholds"]) if c and v != best}
        print(f"per-class thresholds at {key} (from p_occ > {best:g}): {moved or 'none moved'}")
        print(f"mIoU at {key}: single {per_class['miou_single']:.2f}, per-class in-sample "
              f"{per_class['miou_in_sample']:.2f}" + (f", cross-fitted over the houses {per_class['miou_cross_fitted']:.2f}"
                                                       if "miou_cross_fitted" in per_class else ""))
    if args.out:
        atomic_write_json(args.out, {"ckpt": args.ckpt, "data": args.data, "sweep": res})
    if args.save_best:
        readout = {"occupied_above": float(best), "chosen_on": str(args.data), "level": key, "miou": miou}
        if per_class is not None:
            readout.update(occupied_above=[float(v) for v in per_class["thresholds"]],
                           miou=per_class["miou_in_sample"], miou_cross_fitted=per_class.get("miou_cross_fitted"))
        save_readout(args.ckpt, args.save_best, readout)
        print(f"wrote {args.save_best}: read at p_occ > {'the per-class thresholds' if per_class else f'{best:g}'} "
              f"(mIoU {readout['miou']:.2f} at {key} on {args.data}, in-sample)")
    return res


def cli() -> None:
    """The console command `ver-fit-threshold`: main() with input errors as one line and exit code 2."""
    from ver_sim.cli import run

    run(main)


if __name__ == "__main__":
    cli()
