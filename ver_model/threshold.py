"""The two-stage occupancy readout and its fit on held-out houses (scripts/fit_threshold.py, the command
`ver-fit-threshold`, runs them; never fit on val_unseen): a cell is occupied where p_occ = 1 - p_empty > P and then
takes the most likely occupied class (losses.occupancy_classes). IoU over the occupied cells rewards calling an
uncertain cell occupied, and a focal loss leaves p_occ under-confident, so 0.5 need not be the best reading.

- sweep: the volume's IoU and mIoU at every level read at each P of a list, beside the model's own decision (the
  argmax of the softmax, or, for a model trained with model.occupancy_split, p_occ > 0.5 or the P its checkpoint
  carries); one forward pass per viewpoint serves every P. save_readout: a copy of a checkpoint that carries the P
  chosen (evaluate, eval_perception.py and the viewer then read the model at it).
- fit_per_class, per_class_report: one threshold per class (the threshold of a cell's most likely occupied class)
  by coordinate ascent over a grid on the mIoU, from the best single P; in-sample and cross-fitted (fitted on half
  the folder's houses, scored on the other half, both ways, the confusions pooled).
- auroc, fit_dual, part_needed, visibility_report: do the cells no view reaches carry a signal that the single P
  leaves under it? The AUROC of p_occ per visibility state (observed, occluded, outside every view, unobserved);
  one P for the observed cells and another for the unobserved ones (ver_sim.fusion's masks: what the depth
  sensor's views give at run time, no label); each part's mIoU alone, the amodal mIoU were either part right, and
  the mIoU either part alone would need for an amodal 20 (issue 11's target) with the other unchanged.
- adjusted_classes, class_priors: the class among the occupied as the argmax of logit_k - tau log pi_k (post-hoc
  logit adjustment, Menon et al., ICLR 2021; pi the occupied classes' shares in the training labels at each level,
  counts + 1): is the class stage biased towards the frequent classes (tau > 0 helps) or, after a class-weighted
  loss, towards the rare ones (tau < 0 helps)? The occupancy decision is unchanged.
"""
from __future__ import annotations

import numpy as np
import torch

from ver_sim.categories import IGNORE, NUM_CLASSES
from ver_sim.fusion import OBSERVED, OCCLUDED, OUTSIDE
from ver_sim.progress import progress

from .data import collate, label_counts, to_device
from .losses import occupancy_classes
from .perception_metrics import OccupancyMetric
from .train import checkpoint


def adjusted_classes(logits: torch.Tensor, occupied_above: float, bias: torch.Tensor) -> torch.Tensor:
    """The two-stage reading at p_occ > occupied_above with `bias` (K - 1,) added to the occupied classes' logits
    before their argmax; p_occ is the unbiased model's."""
    cls = (logits[:, 1:] + bias.view(1, -1, *[1] * (logits.dim() - 2))).argmax(1) + 1
    occupied = occupancy_classes(logits, True, occupied_above) > 0             # the unadjusted model's occupancy
    return torch.where(occupied, cls, torch.zeros_like(cls))


def class_priors(dataset, n_levels: int) -> list[torch.Tensor]:
    """Per level, the occupied classes' shares (K - 1,) of the labels (data.label_counts, counts + 1)."""
    out = []
    for lvl in range(n_levels):
        c = torch.as_tensor(label_counts(dataset, lvl)[1:], dtype=torch.float64) + 1
        out.append((c / c.sum()).float())
    return out


def sweep(model, dataset, thresholds, limit=None, device="cpu", keep_level=None, adjust=(), priors=None) -> dict:
    """{reading: {level key: OccupancyMetric.compute()}} for "own" and each threshold; with `adjust` (taus) and
    `priors` (class_priors), also "P, tau=T" for each threshold and tau (adjusted_classes with bias -tau log pi).
    keep_level: also return, under
    "kept", that level's p_empty, most likely occupied class and label of every cell of every viewpoint (N, cells)
    and each viewpoint's file (N,), for fit_per_class."""
    model.eval()
    dev = torch.device(device)
    keys = ["x".join(str(v) for v in shape) for shape in model.shapes]
    readings = {"own": None, **{f"{t:g}": t for t in thresholds}}
    adjusted = {f"{t:g}, tau={a:g}": (t, a) for t in thresholds for a in adjust}
    metrics = {r: [OccupancyMetric() for _ in keys] for r in [*readings, *adjusted]}
    n = len(dataset) if limit is None else min(limit, len(dataset))
    kept = {"p_empty": [], "cls": [], "gt": [], "vis": [], "file": [str(dataset.items[i][0]) for i in range(n)]}
    with torch.no_grad():
        for i in progress(range(n), desc="threshold sweep", unit="vp"):
            b = to_device(collate([dataset[i]]), dev)
            out = model(b)
            for lvl in range(len(keys)):
                logits, gt = out["occupancy"][lvl], b["occupancy"][lvl][0].cpu().numpy()
                for r, t in readings.items():                  # t None: the model's own decision
                    metrics[r][lvl].add(model.classes(logits, t)[0].cpu().numpy(), gt)
                for r, (t, a) in adjusted.items():
                    bias = (-a * priors[lvl].log()).to(logits.device)
                    metrics[r][lvl].add(adjusted_classes(logits, t, bias)[0].cpu().numpy(), gt)
                if lvl == keep_level:
                    kept["p_empty"].append(logits.float().softmax(1)[0, 0].flatten().cpu().numpy())
                    kept["cls"].append((logits[0, 1:].argmax(0) + 1).flatten().cpu().numpy().astype(np.uint8))
                    kept["gt"].append(gt.flatten())
                    vis = dataset.visibility(i, keys[lvl])
                    if vis is not None:
                        kept["vis"].append(vis.flatten())
    res = {r: {k: m.compute() for k, m in zip(keys, ms)} for r, ms in metrics.items()}
    if keep_level is not None:
        if len(kept["vis"]) != n:                              # masks on every viewpoint or none used
            kept.pop("vis")
        res["kept"] = {k: (np.stack(v) if k != "file" else np.asarray(v)) for k, v in kept.items()}
    return res


def _metric(kept: dict, idx: np.ndarray, thresholds: np.ndarray) -> OccupancyMetric:
    """The OccupancyMetric of viewpoints idx read at per-class thresholds (K,): the rule of
    losses.occupancy_classes, in the same float32 arithmetic (p_empty < 1 - P), so a model read at them scores this."""
    cls = kept["cls"][idx].astype(np.int64)
    m = OccupancyMetric()
    m.add(np.where(kept["p_empty"][idx] < (np.float32(1) - np.asarray(thresholds, np.float32))[cls], cls, 0),
          kept["gt"][idx])
    return m


def _miou(kept: dict, idx: np.ndarray, thresholds: np.ndarray) -> float:
    return _metric(kept, idx, thresholds).compute()["miou"]


def fit_per_class(kept: dict, idx: np.ndarray, grid, start: float, rounds: int = 3) -> np.ndarray:
    """Per-class thresholds (K,; entry 0 unused, left at start) maximising the mIoU of viewpoints idx: coordinate
    ascent over the classes, each tried at every value of grid, from `start` for all; a change is kept only where it
    raises the mIoU (so the result is never below the single threshold on idx)."""
    p = np.full(NUM_CLASSES, float(start))
    best = _miou(kept, idx, p)
    for _ in range(rounds):
        changed = False
        for c in range(1, NUM_CLASSES):
            for v in grid:
                q = p.copy()
                q[c] = v
                score = _miou(kept, idx, q)
                if score > best + 1e-9:
                    best, p, changed = score, q, True
        if not changed:
            break
    return p


def per_class_report(kept: dict, grid, start: float) -> dict:
    """fit_per_class on every viewpoint (in-sample), and cross-fitted: the folder's files (houses) in two halves,
    fitted on each and read on the other, the two confusions pooled, beside the single threshold on the same cells."""
    every = np.arange(len(kept["file"]))
    p = fit_per_class(kept, every, grid, start)
    files = sorted(set(kept["file"].tolist()))
    out = {"thresholds": p.tolist(), "single": start,
           "miou_single": _miou(kept, every, np.full(NUM_CLASSES, start)),
           "miou_in_sample": _miou(kept, every, p)}
    if len(files) >= 2:
        halves = (files[:len(files) // 2], files[len(files) // 2:])
        pooled = OccupancyMetric()
        for fit_on, read_on in (halves, halves[::-1]):
            a, b = (np.where(np.isin(kept["file"], h))[0] for h in (fit_on, read_on))
            pooled.hist += _metric(kept, b, fit_per_class(kept, a, grid, start)).hist
        out["miou_cross_fitted"] = pooled.compute()["miou"]
    return out


def auroc(score: np.ndarray, positive: np.ndarray) -> float | None:
    """The area under the ROC curve of `score` for the boolean `positive` (Mann-Whitney U over the ranks, ties at
    their mean rank): the chance that a random positive scores above a random negative. None without both kinds."""
    from scipy.stats import rankdata

    score, positive = np.asarray(score, np.float64).ravel(), np.asarray(positive, bool).ravel()
    n_pos, n_neg = int(positive.sum()), int((~positive).sum())
    if not n_pos or not n_neg:
        return None
    ranks = rankdata(score)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def _dual_confusions(kept: dict, idx: np.ndarray, grid) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The (K, K) confusions of viewpoints idx, their observed cells and their unobserved cells apart, read at each
    P of grid (the rule of _metric): the confusion of a reading with P_obs and P_unobs is the sum of one of each."""
    cls, gt, seen = kept["cls"][idx].astype(np.int64), kept["gt"][idx], kept["vis"][idx] == OBSERVED
    out = ([], [])
    for part, mask in enumerate((seen, ~seen)):
        for t in grid:
            m = OccupancyMetric()
            pred = np.where(kept["p_empty"][idx] < np.float32(1) - np.float32(t), cls, 0)
            m.add(pred[mask], gt[mask])
            out[part].append(m.hist.copy())
    return out


def _miou_of(hist: np.ndarray) -> float:
    m = OccupancyMetric()
    m.hist = hist
    return m.compute()["miou"]


def fit_dual(kept: dict, idx: np.ndarray, grid) -> tuple[float, float]:
    """(P_obs, P_unobs) on grid with the best mIoU of viewpoints idx (the first of any tie, observed P first)."""
    obs, unobs = _dual_confusions(kept, idx, grid)
    best, pair = -1.0, None
    for i, a in enumerate(obs):
        for j, b in enumerate(unobs):
            score = _miou_of(a + b)
            if score > best + 1e-12:
                best, pair = score, (float(grid[i]), float(grid[j]))
    return pair


def part_needed(part: np.ndarray, other: np.ndarray, target: float) -> float | None:
    """The mIoU one part's cells alone would need for the amodal mIoU (that part's confusion plus `other`'s) to
    reach `target`, if that part improves by calling the same fraction f of every class's cells right that it calls
    wrong now (the confusion (1 - f) part + f diag(its labels)), found by bisection on f; None if even f = 1 falls
    short. One model of improvement among many: a yardstick, not a forecast."""
    right = np.diag(part.sum(1))
    at = lambda f: (1 - f) * part + f * right                                   # noqa: E731
    if _miou_of(at(1.0) + other) < target:
        return None
    lo, hi = 0.0, 1.0
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if _miou_of(at(mid) + other) < target else (lo, mid)
    return _miou_of(at(hi))


def visibility_report(kept: dict, grid, single: float, target: float = 20.0) -> dict:
    """The AUROC of p_occ per visibility state, and the two-threshold readout (observed / unobserved cells) fitted
    in-sample and cross-fitted over the folder's houses, beside the single P on the same cells; at the single P,
    each part's mIoU alone, the amodal mIoU were either part right, and the mIoU either part would need for an
    amodal `target` with the other unchanged (part_needed; issue 11's 20 by default)."""
    vis, gt, p_occ = kept["vis"], kept["gt"], 1 - kept["p_empty"].astype(np.float64)
    labelled = gt != IGNORE
    out = {"auroc": {}, "labelled_occupied_share": {}}
    for name, mask in (("observed", vis == OBSERVED), ("occluded", vis == OCCLUDED), ("outside", vis == OUTSIDE),
                       ("unobserved", vis != OBSERVED), ("every cell", np.ones_like(vis, bool))):
        m = mask & labelled
        out["auroc"][name] = auroc(p_occ[m], gt[m] > 0)
        out["labelled_occupied_share"][name] = float((gt[m] > 0).mean()) if m.any() else None
    every = np.arange(len(kept["file"]))
    grid = sorted(grid)
    p_obs, p_unobs = fit_dual(kept, every, grid)
    obs, unobs = _dual_confusions(kept, every, [single, p_obs, p_unobs])
    out.update(single=single, thresholds={"observed": p_obs, "unobserved": p_unobs},
               miou_single=_miou_of(obs[0] + unobs[0]), miou_in_sample=_miou_of(obs[1] + unobs[2]),
               # what each part holds back at the single P: the amodal mIoU were its cells called right
               miou_observed_perfect=_miou_of(np.diag(obs[0].sum(1)) + unobs[0]),
               miou_unobserved_perfect=_miou_of(obs[0] + np.diag(unobs[0].sum(1))),
               miou_observed_alone=_miou_of(obs[0]), miou_unobserved_alone=_miou_of(unobs[0]), target=target,
               observed_needed=part_needed(obs[0].astype(np.float64), unobs[0], target),
               unobserved_needed=part_needed(unobs[0].astype(np.float64), obs[0], target))
    files = sorted(set(kept["file"].tolist()))
    if len(files) >= 2:
        halves = (files[:len(files) // 2], files[len(files) // 2:])
        pooled, fits = 0, []
        for fit_on, read_on in (halves, halves[::-1]):
            a, b = (np.where(np.isin(kept["file"], h))[0] for h in (fit_on, read_on))
            fit = fit_dual(kept, a, grid)
            o, u = _dual_confusions(kept, b, list(fit))
            pooled, fits = pooled + o[0] + u[1], fits + [fit]
        out.update(miou_cross_fitted=_miou_of(pooled), cross_fits=fits)
    return out


def save_readout(src, dst, readout: dict) -> None:
    """A copy of checkpoint `src` at `dst` (written atomically) carrying `readout`; `src` is not touched."""
    ck = checkpoint.load(src, "perception")
    ck.pop("format")
    checkpoint.save(dst, **{**ck, "readout": readout})
