"""How far colour alone goes in naming a pixel's class: the best per-pixel classifier that sees only the pixel's RGB
(quantised), fit on one set of rendered views and scored on another. A diagnostic of issue 11's 2D semantic head,
not a model: where this classifier scores a class at 0 IoU, naming that class needs shape or context, which a network
trained for a few hundred steps may not have learned yet; where it scores well, a 2D head below it has not even
learned the colour.

    python benchmarks/diag_colour.py --fit out/pdata40p/train36 --eval out/pdata40p/hold4 [--bins 16] [--every 4]

The classifier is the majority class of each RGB bin (bins per channel) over the fitting views' labelled pixels,
which is the Bayes rule for the binned colour under the fitting set's frequencies; a bin never seen in fitting takes
the most frequent class. Printed: pixel accuracy, mIoU over the classes labelled, and the IoU per class, as
eval_perception's 2D table (the same labelled pixels: 0 and 255 ignored).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ver_model.train.perception import pixel_iou  # noqa: E402
from ver_sim.categories import CLASS_NAMES, EMPTY, IGNORE, NUM_CLASSES  # noqa: E402


def views(folder: Path, every: int):
    """(rgb (V, H, W, 3) uint8, semantic (V, H, W) uint8) of every `every`-th viewpoint of every .h5 in folder."""
    files = sorted(folder.glob("*.h5"))
    if not files:
        raise SystemExit(f"{folder}: no .h5 dataset files (render them with scripts/render_dataset.py)")
    k = 0
    for f in files:
        with h5py.File(f, "r") as h:
            for vid in h.keys():
                k += 1
                if (k - 1) % every:
                    continue
                g = h[vid]
                if "semantic" not in g:
                    raise SystemExit(f"{f}: viewpoint {vid} has no 'semantic' (render it again with "
                                     "scripts/render_dataset.py)")
                yield g["rgb"][()], g["semantic"][()]


def bin_index(rgb: np.ndarray, bins: int) -> np.ndarray:
    q = (rgb.astype(np.int64) * bins) // 256
    return (q[..., 0] * bins + q[..., 1]) * bins + q[..., 2]


def labelled(sem: np.ndarray) -> np.ndarray:
    return (sem != EMPTY) & (sem != IGNORE)


def fit(source, bins: int) -> np.ndarray:
    """-> (bins^3,) the majority class of each colour bin."""
    counts = np.zeros((bins ** 3, NUM_CLASSES), np.int64)
    for rgb, sem in source:
        m = labelled(sem)
        counts += np.bincount(bin_index(rgb, bins)[m] * NUM_CLASSES + sem[m].astype(np.int64),
                              minlength=bins ** 3 * NUM_CLASSES).reshape(bins ** 3, NUM_CLASSES)
    rule = counts.argmax(1)
    rule[counts.sum(1) == 0] = int(counts.sum(0).argmax())
    return rule


def confusion(rule: np.ndarray, source, bins: int) -> np.ndarray:
    c = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    for rgb, sem in source:
        m = labelled(sem)
        c += np.bincount(sem[m].astype(np.int64) * NUM_CLASSES + rule[bin_index(rgb, bins)[m]],
                         minlength=NUM_CLASSES ** 2).reshape(NUM_CLASSES, NUM_CLASSES)
    return c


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
