"""Perception metrics as the peers compute them (reference/perception.md §2-§5).

- Occupancy (OccNet/VER `SSCMetrics`, SurroundOcc): a confusion matrix accumulated over the split,
  IGNORE voxels dropped; IoU = geometry (occupied vs empty, any class); mIoU = mean IoU of the 16
  classes (empty excluded), over the classes present in the ground truth or the predictions.
- Detection (votenet `eval_det_cls`, mmdet3d `indoor_eval`): per class, detections of all scans
  sorted by score, greedy matching at IoU > 0.5 (strict), AP = area under the interpolated
  precision-recall curve; mAP and mAR (final recall) = means over the classes with ground truth.
- Layout: mean 3D IoU of the predicted cuboid with the room's (oriented-box IoU, true z overlap).
"""
from __future__ import annotations

from collections import defaultdict

import numpy as np

from ver_sim.categories import IGNORE, NUM_CLASSES
from ver_sim.geometry import box3d_iou, points_in_boxes


class OccupancyMetric:
    def __init__(self):
        self.hist = np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=np.int64)

    def add(self, pred: np.ndarray, gt: np.ndarray) -> None:
        m = gt != IGNORE
        g, p = gt[m].astype(np.int64), pred[m].astype(np.int64)
        self.hist += np.bincount(g * NUM_CLASSES + p, minlength=NUM_CLASSES ** 2).reshape(NUM_CLASSES, NUM_CLASSES)

    def compute(self) -> dict:
        h = self.hist
        tp = h[1:, 1:].sum()
        fp = h[0, 1:].sum()
        fn = h[1:, 0].sum()
        iou = tp / max(tp + fp + fn, 1)
        diag = np.diag(h)[1:].astype(np.float64)
        union = h.sum(0)[1:] + h.sum(1)[1:] - diag
        per = np.where(union > 0, diag / np.maximum(union, 1), np.nan)
        return {"iou": 100 * float(iou), "miou": 100 * float(np.nanmean(per)) if np.isfinite(per).any() else 0.0,
                "per_class_iou": [None if np.isnan(x) else 100 * float(x) for x in per]}


def voc_ap(rec: np.ndarray, prec: np.ndarray) -> float:
    """Area under the interpolated precision-recall curve (votenet `voc_ap`, use_07_metric=False)."""
    mrec = np.concatenate(([0.0], rec, [1.0]))
    mpre = np.concatenate(([0.0], prec, [0.0]))
    for i in range(len(mpre) - 1, 0, -1):
        mpre[i - 1] = max(mpre[i - 1], mpre[i])
    i = np.where(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[i + 1] - mrec[i]) * mpre[i + 1]))


class DetectionMetric:
    """add(sample_id, pred_boxes [P,7], pred_classes [P], scores [P], gt_boxes [G,7], gt_classes [G])."""

    def __init__(self, iou_threshold: float = 0.5):
        self.t = iou_threshold
        self.preds = defaultdict(list)     # class -> [(score, sample, box)]
        self.gts = defaultdict(dict)       # class -> sample -> boxes

    def add(self, sample, pb, pc, ps, gb, gc):
        for b, c, s in zip(pb, pc, ps):
            self.preds[int(c)].append((float(s), sample, np.asarray(b, np.float64)))
        for c in np.unique(gc):
            self.gts[int(c)][sample] = np.asarray(gb, np.float64)[np.asarray(gc) == c]

    def compute(self) -> dict:
        aps, ars, per = [], [], {}
        for c, by_sample in self.gts.items():
            npos = sum(len(v) for v in by_sample.values())
            dets = sorted(self.preds.get(c, []), key=lambda x: -x[0])
            used = {s: np.zeros(len(v), bool) for s, v in by_sample.items()}
            tp = np.zeros(len(dets))
            for k, (_, s, box) in enumerate(dets):
                g = by_sample.get(s)
                if g is None or not len(g):
                    continue
                ious = box3d_iou(box[None], g)[0]
                j = int(np.argmax(ious))
                if ious[j] > self.t and not used[s][j]:
                    tp[k], used[s][j] = 1, True
            fp = 1 - tp
            ctp, cfp = np.cumsum(tp), np.cumsum(fp)
            rec = ctp / max(npos, 1)
            prec = ctp / np.maximum(ctp + cfp, np.finfo(np.float64).eps)
            ap = voc_ap(rec, prec) if len(dets) else 0.0
            ar = float(rec[-1]) if len(dets) else 0.0
            aps.append(ap)
            ars.append(ar)
            per[c] = {"ap": 100 * ap, "ar": 100 * ar, "gt": npos}
        return {"map": 100 * float(np.mean(aps)) if aps else 0.0, "mar": 100 * float(np.mean(ars)) if ars else 0.0,
                "per_class": per}


def boxes_localised(query_boxes: np.ndarray, gt_boxes: np.ndarray, threshold: float = 0.25) -> int:
    """How many ground-truth boxes [G, 7] some query box [Q, 7] overlaps at IoU > threshold, whatever the
    queries' scores and classes: the ceiling the box regression puts on recall (a diagnostic, not a metric of
    the peers)."""
    if not len(gt_boxes) or not len(query_boxes):
        return 0
    return int((box3d_iou(query_boxes, gt_boxes).max(0) > threshold).sum())


def boxes_seeded(points: np.ndarray, gt_boxes: np.ndarray) -> int:
    """How many ground-truth boxes [G, 7] hold at least one of the query reference points [Q, 3] (metres) the
    box head starts from (a diagnostic: a box no query starts in must be reached by the regression alone)."""
    if not len(gt_boxes) or not len(points):
        return 0
    return int(points_in_boxes(points, gt_boxes).any(0).sum())


class LayoutMetric:
    def __init__(self):
        self.ious = []

    def add(self, pred: np.ndarray, gt: np.ndarray) -> None:
        self.ious.append(float(box3d_iou(np.asarray(pred)[None], np.asarray(gt)[None])[0, 0]))

    def compute(self) -> dict:
        return {"layout_iou": 100 * float(np.mean(self.ious)) if self.ious else 0.0, "n": len(self.ious)}


def viewpoint_variance_share(features: np.ndarray) -> float:
    """features (N viewpoints, C, ...): the share of the features' variance that differs between
    viewpoints, sum over (channel, cell) of the variance over viewpoints / the variance of each channel
    around its mean over all viewpoints and cells. 0: the same volume everywhere (a per-cell constant,
    e.g. a learned query that ignores the images); 1: no per-cell constant at all."""
    f = np.asarray(features, np.float64).reshape(len(features), features.shape[1], -1)      # (N, C, cells)
    within = f.var(0).sum()
    total = ((f - f.mean((0, 2), keepdims=True)) ** 2).mean(0).sum()
    return float(within / total) if total > 0 else 0.0
