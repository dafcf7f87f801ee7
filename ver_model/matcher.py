"""Hungarian matching of predicted to ground-truth boxes (DETR's HungarianMatcher, BEVFormer's costs:
focal classification cost 2.0 + L1 box cost 0.25, optional GIoU cost), solved with scipy."""
from __future__ import annotations

import torch
from scipy.optimize import linear_sum_assignment

from ver_sim.geometry import box3d_iou_pairs


def box_params(boxes: torch.Tensor) -> torch.Tensor:
    """[..., 7] -> [..., 8] = centre, log size, sin yaw, cos yaw: the space the L1 terms use."""
    return torch.cat([boxes[..., :3], torch.log(boxes[..., 3:6].clamp(min=1e-3)), torch.sin(boxes[..., 6:7]),
                      torch.cos(boxes[..., 6:7])], -1)


@torch.no_grad()
def hungarian_match(logits, boxes, targets, cost_class=2.0, cost_l1=0.25, cost_giou=0.0, alpha=0.25, gamma=2.0):
    """logits (B, Q, K), boxes (B, Q, 7); targets: list of (classes (T,), boxes (T, 7)) with classes in
    0..K-1. Returns a list of (pred_idx, tgt_idx) int64 tensors per batch element."""
    out = []
    for b, (tcls, tbox) in enumerate(targets):
        if len(tcls) == 0:
            out.append((torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.long)))
            continue
        p = logits[b].sigmoid()
        neg = (1 - alpha) * p ** gamma * (-(1 - p + 1e-8).log())
        pos = alpha * (1 - p) ** gamma * (-(p + 1e-8).log())
        c = cost_class * (pos[:, tcls] - neg[:, tcls])
        c = c + cost_l1 * torch.cdist(box_params(boxes[b]), box_params(tbox), p=1)
        if cost_giou:
            q, t = boxes[b].shape[0], tbox.shape[0]
            g = box3d_iou_pairs(boxes[b][:, None].expand(q, t, 7), tbox[None].expand(q, t, 7), generalized=True)
            c = c - cost_giou * g
        i, j = linear_sum_assignment(c.cpu().numpy())
        out.append((torch.as_tensor(i, dtype=torch.long), torch.as_tensor(j, dtype=torch.long)))
    return out
