"""Losses: softmax focal for occupancy, sigmoid focal + L1 + GIoU for detection, L1 + GIoU for layout.

The task weights [2.0, 0.25, 0.25] (occupancy, detection, layout) are the paper's (§3.1).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from ver_sim.categories import IGNORE
from ver_sim.geometry import box3d_iou_pairs

from .matcher import box_params, hungarian_match


def softmax_focal(logits: torch.Tensor, target: torch.Tensor, gamma: float = 2.0) -> torch.Tensor:
    """logits (B, K, ...), target (B, ...) long with IGNORE -> mean focal loss over the valid voxels."""
    valid = target != IGNORE
    if not valid.any():
        return logits.sum() * 0
    logp = F.log_softmax(logits, 1)
    t = torch.where(valid, target, torch.zeros_like(target))
    lp = logp.gather(1, t[:, None])[:, 0]
    loss = -((1 - lp.exp()) ** gamma) * lp
    return loss[valid].mean()


def sigmoid_focal(logits: torch.Tensor, target: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0) -> torch.Tensor:
    """torchvision's sigmoid_focal_loss (sum): logits and one-hot targets of the same shape."""
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = p * target + (1 - p) * (1 - target)
    loss = ce * (1 - p_t) ** gamma
    a_t = alpha * target + (1 - alpha) * (1 - target)
    return (a_t * loss).sum()


def occupancy_loss(logits_per_level, targets_per_level, gamma: float, level_weights: str = "equal"):
    n = len(logits_per_level)
    w = [1.0] * n if level_weights == "equal" else [0.5 ** (n - 1 - i) for i in range(n)]
    total = sum(wi * softmax_focal(l, t, gamma) for wi, l, t in zip(w, logits_per_level, targets_per_level))
    return total / sum(w)


def detection_loss(logits, boxes, targets, cfg):
    """logits (B, Q, 11), boxes (B, Q, 7); targets list of (classes, boxes). Returns (loss, parts)."""
    match = hungarian_match(logits, boxes, targets, cost_class=2.0, cost_l1=0.25, alpha=cfg.focal_alpha, gamma=cfg.focal_gamma)
    onehot = torch.zeros_like(logits)
    pb, tb = [], []
    for b, ((i, j), (tcls, tbox)) in enumerate(zip(match, targets)):
        onehot[b, i, tcls[j]] = 1.0
        pb.append(boxes[b, i])
        tb.append(tbox[j])
    n = max(1, sum(len(t[0]) for t in targets))
    l_cls = sigmoid_focal(logits, onehot, cfg.focal_alpha, cfg.focal_gamma) / n
    pb, tb = torch.cat(pb), torch.cat(tb)
    if len(pb):
        l_l1 = F.l1_loss(box_params(pb), box_params(tb), reduction="sum") / n
        l_giou = (1 - box3d_iou_pairs(pb, tb, generalized=True)).sum() / n
    else:
        l_l1 = l_giou = boxes.sum() * 0
    loss = cfg.det_cls * l_cls + cfg.det_l1 * l_l1 + cfg.det_giou * l_giou
    return loss, {"det_cls": float(l_cls.detach()), "det_l1": float(l_l1.detach()), "det_giou": float(l_giou.detach())}


def layout_loss(pred, target, valid, cfg):
    """pred (B, 7), target (B, 7), valid (B,) bool."""
    if not valid.any():
        return pred.sum() * 0, {"layout_l1": 0.0, "layout_giou": 0.0}
    p, t = pred[valid], target[valid]
    l1 = F.l1_loss(box_params(p), box_params(t))
    giou = (1 - box3d_iou_pairs(p, t, generalized=True)).mean()
    return cfg.layout_l1 * l1 + cfg.layout_giou * giou, {"layout_l1": float(l1.detach()), "layout_giou": float(giou.detach())}
