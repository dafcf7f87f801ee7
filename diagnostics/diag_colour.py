"""How far colour alone goes in naming a pixel's class: the best per-pixel classifier that sees only the pixel's RGB
(quantised), fit on one set of rendered views and scored on another. A diagnostic of the 2D semantic head,
not a model: where this classifier scores a class at 0 IoU, naming that class needs shape or context, which a network
trained for a few hundred steps may not have learned yet; where it scores well, a 2D head below it has not even
learned the colour.

    python diagnostics/diag_colour.py --fit out/pdata40p/train36 --eval out/pdata40p/hold4 [--bins 16] [--every 4]

The classifier is the majority class of each RGB bin (bins per channel) over the fitting views' labelled pixels,
which is the Bayes rule for the binned colour under the fitting set's frequencies; a bin never seen in fitting takes
the most frequent class. Printed: pixel accuracy, mIoU over the classes labelled, and the IoU per class, as
eval_perception's 2D table (the same labelled pixels: 0 and 255 ignored).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from ver_model.baselines import confusion, fit, views
from ver_model.train.perception import pixel_iou
from ver_sim.categories import CLASS_NAMES


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fit", type=Path, required=True, help="rendered views to fit the colour rule on")
    ap.add_argument("--eval", type=Path, required=True, help="rendered views to score it on")
    ap.add_argument("--bins", type=int, default=16, help="bins per RGB channel")
    ap.add_argument("--every", type=int, default=1, help="fit on every n-th viewpoint only")
    a = ap.parse_args(argv)
    rule = fit(views(a.fit, a.every), a.bins)
    r = pixel_iou(confusion(rule, views(a.eval, 1), a.bins))
    names = CLASS_NAMES[1:]
    print("| colour-only rule | pixel acc. | mIoU | " + " | ".join(names) + " |")
    print("|---|---|---|" + "---|" * len(names))
    cells = ["-" if v is None else f"{v:.1f}" for v in r["per_class_iou"]]
    print(f"| {a.bins}^3 bins | {r['pixel_acc']:.1f} | {r['miou']:.2f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
