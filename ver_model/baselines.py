"""How far colour alone goes in naming a pixel's class: the best per-pixel classifier that sees only the pixel's RGB
(quantised), fit on one set of rendered views and scored on another (diagnostics/diag_colour.py), and the classes of
the colour-fitted RGB-D baseline (diagnostics/depth_baseline.py --colour-fit). Not a model: where this classifier
scores a class at 0 IoU, naming that class needs shape or context; where it scores well, a 2D head below it has not
even learned the colour.

The classifier is the majority class of each RGB bin (bins per channel) over the fitting views' labelled pixels,
which is the Bayes rule for the binned colour under the fitting set's frequencies; a bin never seen in fitting takes
the most frequent class. Labelled pixels are those of eval_perception's 2D table (0 and 255 ignored).
"""
from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from ver_sim.categories import EMPTY, IGNORE, NUM_CLASSES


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
