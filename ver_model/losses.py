"""Losses: softmax focal for occupancy (optionally class-weighted, optionally with MonoScene's
scene-class affinity terms or the Lovasz-softmax surrogate of the IoU), sigmoid focal + L1 + GIoU for
detection, L1 + GIoU for layout.

The task weights [2.0, 0.25, 0.25] (occupancy, detection, layout) are the paper's (§3.1); they are
applied once, in VERPerception.loss (the detection terms inside are weighted 1 unless the released
code's weights are asked for).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from ver_sim.categories import IGNORE
from ver_sim.geometry import box3d_iou_pairs

from .matcher import box_params, hungarian_match


def softmax_focal(logits: torch.Tensor, target: torch.Tensor, gamma: float = 2.0,
                  class_weights: torch.Tensor | None = None, cell_weight: torch.Tensor | None = None) -> torch.Tensor:
    """logits (B, K, ...), target (B, ...) long with IGNORE -> focal loss over the valid voxels: the mean,
    or with class_weights (K,) the weighted mean (each voxel weighted by its target class's weight); cell_weight
    (B, ...) multiplies each voxel's weight (loss.unobserved_weight), the mean stays a weighted mean."""
    valid = target != IGNORE
    if not valid.any():
        return logits.sum() * 0
    logp = F.log_softmax(logits.float(), 1)
    t = torch.where(valid, target, torch.zeros_like(target))
    lp = logp.gather(1, t[:, None])[:, 0]
    loss = -((1 - lp.exp()) ** gamma) * lp
    if class_weights is None and cell_weight is None:
        return loss[valid].mean()
    w = (class_weights[t] if class_weights is not None else torch.ones_like(loss)) * valid
    if cell_weight is not None:
        w = w * cell_weight
    return (loss * w).sum() / w.sum().clamp(min=1e-6)


def scal_losses(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """MonoScene's scene-class affinity: geo_scal (precision, recall and specificity of "occupied" as
    BCE towards 1) + sem_scal (the same per class present). logits (B, K, ...), target (B, ...)."""
    valid = target != IGNORE
    p = F.softmax(logits.float(), 1)
    t = torch.where(valid, target, torch.zeros_like(target))
    v = valid.float()

    def prs(prob, gt):
        inter = (prob * gt * v).sum()
        prec = inter / (prob * v).sum().clamp(min=1e-6)
        rec = inter / (gt * v).sum().clamp(min=1e-6)
        spec = ((1 - prob) * (1 - gt) * v).sum() / ((1 - gt) * v).sum().clamp(min=1e-6)
        one = torch.ones_like(prec)
        return sum(F.binary_cross_entropy(x.clamp(1e-6, 1 - 1e-6), one) for x in (prec, rec, spec))

    occ = (t != 0).float()
    geo = prs(1 - p[:, 0], occ)
    present = [k for k in torch.unique(t[valid]).tolist() if k != 0]
    sem = sum(prs(p[:, k], (t == k).float()) for k in present) / max(len(present), 1)
    return geo + sem


def lovasz_softmax(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The Lovasz-softmax loss (Berman, Rannen Triki and Blaschko, CVPR 2018): for each class c present
    among the valid cells, the Lovasz extension of the Jaccard loss 1 - IoU_c evaluated at the errors
    m_i = |1[y_i = c] - p_i(c)|: the errors sorted in decreasing order, dotted with the increments of the Jaccard
    loss of the prefixes of that order (the loss of calling the first i cells wrong). It equals 1 - IoU_c
    at one-hot predictions and is a convex, piecewise-linear surrogate between them; the mean over the classes
    present. All valid cells of the batch count as one set (the dataset's IoU, not an image's). logits (B, K, ...),
    target (B, ...) long with IGNORE. TPVFormer adds it to its occupancy cross-entropy."""
    valid = target != IGNORE
    if not valid.any():
        return logits.sum() * 0
    k = logits.shape[1]
    p = F.softmax(logits.float(), 1).movedim(1, -1)[valid]                     # (N, K)
    t = target[valid]
    present = torch.zeros(k, dtype=torch.bool, device=t.device)
    present[t] = True
    gt = F.one_hot(t, k).to(p.dtype)[:, present]                               # (N, classes present)
    errors, order = (gt - p[:, present]).abs().sort(0, descending=True)
    gt_sorted = gt.gather(0, order)
    n_gt = gt_sorted.sum(0)
    intersection = n_gt - gt_sorted.cumsum(0)                                  # cells of c not yet called wrong
    union = n_gt + (1 - gt_sorted).cumsum(0)
    jaccard = 1 - intersection / union                                         # the loss of the first i cells wrong
    grad = torch.cat([jaccard[:1], jaccard[1:] - jaccard[:-1]], 0)
    return (errors * grad).sum(0).mean()


def lovasz_softmax_occupied(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """lovasz_softmax of the class among the occupied ones, q = softmax of logits 1..K-1, over the cells labelled
    occupied alone (empty and IGNORE cells left out): the IoU of each occupied class among the occupied cells, the
    quantity split_occupancy_focal's class term is a cross-entropy of. 0 (with a gradient) where no cell is
    occupied."""
    occupied = (target != IGNORE) & (target > 0)
    return lovasz_softmax(logits[:, 1:], torch.where(occupied, target - 1, torch.full_like(target, IGNORE)))


def sigmoid_focal(logits: torch.Tensor, target: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0) -> torch.Tensor:
    """torchvision's sigmoid_focal_loss (sum): logits and one-hot targets of the same shape."""
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = p * target + (1 - p) * (1 - target)
    loss = ce * (1 - p_t) ** gamma
    a_t = alpha * target + (1 - alpha) * (1 - target)
    return (a_t * loss).sum()


def split_occupancy_focal(logits: torch.Tensor, target: torch.Tensor, gamma: float = 2.0,
                          class_weights: torch.Tensor | None = None,
                          cell_weight: torch.Tensor | None = None) -> torch.Tensor:
    """The same K logits read as occupancy times class (p_k = p_occ q_k: a softmax is already this product,
    p_occ = 1 - p_0), supervised in two terms: a binary focal loss of occupied against empty over every
    valid cell, unweighted, and a focal loss of the class among the occupied ones (q = softmax of logits 1..K-1)
    over the occupied cells alone, weighted by `class_weights` (K,; entry 0 unused). The class balance then
    cannot trade geometry: an empty cell is never down-weighted. A departure (model.occupancy_split). cell_weight
    (B, ...) weights each cell in both terms (loss.unobserved_weight); both stay weighted means."""
    valid = target != IGNORE
    if not valid.any():
        return logits.sum() * 0
    logp = F.log_softmax(logits.float(), 1)
    occupied = valid & (target > 0)
    lp_occ = torch.logsumexp(logp[:, 1:], 1)
    lp = torch.where(occupied, lp_occ, logp[:, 0])                              # log p of the binary label
    g = -((1 - lp.exp()) ** gamma) * lp
    if cell_weight is None:
        geometry = g[valid].mean()
    else:
        cw = cell_weight * valid
        geometry = (g * cw).sum() / cw.sum().clamp(min=1e-6)
    logq = logp[:, 1:] - lp_occ[:, None]                                        # log q = log p_k - log p_occ
    t = torch.where(occupied, target - 1, torch.zeros_like(target))
    lq = logq.gather(1, t[:, None])[:, 0]
    term = -((1 - lq.exp()) ** gamma) * lq
    w = (class_weights[t + 1] if class_weights is not None else torch.ones_like(term)) * occupied
    if cell_weight is not None:
        w = w * cell_weight
    return geometry + (term * w).sum() / w.sum().clamp(min=1e-6)


def occupancy_classes(logits: torch.Tensor, split: bool = False, occupied_above=None) -> torch.Tensor:
    """(B, K, ...) logits -> (B, ...) classes. By default the model's own decision: the argmax of the softmax, or,
    for a model trained with the split loss, empty where p_occ <= 0.5 and the most likely class among the occupied
    ones elsewhere (the decision its two terms are trained for). `occupied_above` reads any model in two stages at
    that threshold of p_occ = 1 - p_empty (an evaluation choice: IoU rewards calling an uncertain cell occupied):
    one number for every cell, or K numbers (entry 0 unused), the threshold of the cell's most likely occupied
    class (per-class thresholds, scripts/fit_threshold.py --per-class)."""
    if occupied_above is None:
        if not split:
            return logits.argmax(1)
        occupied_above = 0.5
    cls = logits[:, 1:].argmax(1) + 1
    if isinstance(occupied_above, (int, float)):
        if not 0 < occupied_above < 1:
            raise ValueError(f"occupied_above must lie in (0, 1), got {occupied_above}")
        threshold = torch.tensor(occupied_above, dtype=torch.float32, device=logits.device)
    else:
        t = torch.as_tensor(occupied_above, dtype=torch.float32, device=logits.device)
        if t.shape != (logits.shape[1],) or not bool(((t[1:] > 0) & (t[1:] < 1)).all()):
            raise ValueError(f"occupied_above per class must be {logits.shape[1]} numbers with entries 1... in (0, 1), "
                             f"got {occupied_above}")
        threshold = t[cls]
    occupied = F.softmax(logits.float(), 1)[:, 0] < 1 - threshold
    return torch.where(occupied, cls, torch.zeros_like(cls))


def occupancy_loss(logits_per_level, targets_per_level, gamma: float, level_weights: str = "equal",
                   class_weights: torch.Tensor | None = None, scal: bool = False, split: bool = False,
                   lovasz: float = 0.0, lovasz_class: float = 0.0, cell_weights=None):
    """The focal loss (or, with `split`, split_occupancy_focal; with `scal`, plus MonoScene's affinity terms; with
    `lovasz` > 0, plus that weight times the Lovasz-softmax of the K joint probabilities; with `lovasz_class` > 0,
    plus that weight times the Lovasz-softmax of the class among the cells labelled occupied,
    lovasz_softmax_occupied) at each level, averaged with `level_weights` (equal, or SurroundOcc's 0.5^(M-i) from
    coarse to fine). cell_weights: per level (B, ...) weights of the cells in the focal term (loss.unobserved_weight;
    the affinity and Lovasz terms, set-level ratios, take none)."""
    for name, value in (("lovasz", lovasz), ("lovasz_class", lovasz_class)):
        if value < 0:
            raise ValueError(f"loss.{name} is a Lovasz term's weight: it must be >= 0 (0 turns it off), got {value}")
    n = len(logits_per_level)
    w = [1.0] * n if level_weights == "equal" else [0.5 ** (n - 1 - i) for i in range(n)]
    focal = split_occupancy_focal if split else softmax_focal
    total = 0
    if cell_weights is None:
        cell_weights = [None] * n
    for wi, l, t, cw in zip(w, logits_per_level, targets_per_level, cell_weights):
        term = focal(l, t, gamma, class_weights, cw)
        if scal:
            term = term + scal_losses(l, t)
        if lovasz:
            term = term + lovasz * lovasz_softmax(l, t)
        if lovasz_class:
            term = term + lovasz_class * lovasz_softmax_occupied(l, t)
        total = total + wi * term
    return total / sum(w)


def class_frequency_weights(counts) -> torch.Tensor:
    """MonoScene / SurroundOcc: w_k = 1 / log(count_k + 0.001), normalised to mean 1 over the classes
    seen; classes never seen get weight 1. counts (K,) voxel counts of the training labels."""
    c = torch.as_tensor(counts, dtype=torch.float64)
    w = torch.where(c > 0, 1.0 / torch.log(c + 0.001), torch.ones_like(c))
    seen = c > 1                                           # log(1.001) ~ 0: too few voxels to weigh
    w = torch.where(seen, w, torch.ones_like(w))
    return (w / w[seen].mean()).where(seen, torch.ones_like(w)).float()


def class_enet_weights(counts, c: float = 1.02) -> torch.Tensor:
    """ENet's (Paszke et al. 2016): w_k = 1 / ln(c + p_k), p_k the class's share of the labels, bounded by
    1 / ln(c) (50.5 at c = 1.02); far stronger than 1 / log(count) (class_frequency_weights), whose weights differ
    by less than 2x between the empty cells and a class of a thousandth of them. Normalised to mean 1 over the
    classes seen; classes never seen get weight 1."""
    if not c > 1:
        raise ValueError(f"loss.enet_c must be above 1 (ENet's is 1.02; 1 / ln c bounds the weights), got {c}")
    n = torch.as_tensor(counts, dtype=torch.float64)
    seen = n > 1
    w = 1.0 / torch.log(c + n / n.sum().clamp(min=1))
    return (w / w[seen].mean()).where(seen, torch.ones_like(w)).float()


def detection_loss(logits, boxes, targets, cfg, weights=(1.0, 1.0, 1.0)):
    """logits (B, Q, 11), boxes (B, Q, 7); targets list of (classes, boxes); weights of the focal class,
    L1 and GIoU terms. Matching costs: cfg.match_cls, match_l1, match_giou. Returns (loss, parts)."""
    match = hungarian_match(logits, boxes, targets, cost_class=cfg.match_cls, cost_l1=cfg.match_l1,
                            cost_giou=cfg.match_giou, alpha=cfg.focal_alpha, gamma=cfg.focal_gamma)
    onehot = torch.zeros_like(logits)
    pb, tb = [], []
    for b, ((i, j), (tcls, tbox)) in enumerate(zip(match, targets)):
        onehot[b, i, tcls[j]] = 1.0
        pb.append(boxes[b, i])
        tb.append(tbox[j])
    n = max(1, sum(len(t[0]) for t in targets))
    l_cls = sigmoid_focal(logits.float(), onehot.float(), cfg.focal_alpha, cfg.focal_gamma) / n
    pb, tb = torch.cat(pb), torch.cat(tb)
    if len(pb):
        l_l1 = F.l1_loss(box_params(pb), box_params(tb), reduction="sum") / n
        l_giou = (1 - box3d_iou_pairs(pb, tb, generalized=True)).sum() / n
    else:
        l_l1 = l_giou = boxes.sum() * 0
    loss = weights[0] * l_cls + weights[1] * l_l1 + weights[2] * l_giou
    return loss, {"det_cls": float(l_cls.detach()), "det_l1": float(l_l1.detach()), "det_giou": float(l_giou.detach())}


def layout_loss(pred, target, valid, cfg):
    """pred (B, 7), target (B, 7), valid (B,) bool."""
    if not valid.any():
        return pred.sum() * 0, {"layout_l1": 0.0, "layout_giou": 0.0}
    p, t = pred[valid], target[valid]
    l1 = F.l1_loss(box_params(p), box_params(t))
    giou = (1 - box3d_iou_pairs(p, t, generalized=True)).mean()
    return cfg.layout_l1 * l1 + cfg.layout_giou * giou, {"layout_l1": float(l1.detach()), "layout_giou": float(giou.detach())}
