"""The 2D semantic head (model.image_semantic; a departure from the paper, which supervises the volume alone).

Each view's backbone map is classified per pixel and trained on the renderer's per-pixel classes, so that the
features the CVA samples already say what a surface is. The 3D labels name an object in a few hundred cells of a
viewpoint; the views name it in thousands of pixels. This is MonoOcc's auxiliary semantic loss on the 2D features
(Zheng et al., ICRA 2024), with the rendered classes in place of projected LiDAR labels.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ver_sim.categories import EMPTY, IGNORE, NUM_CLASSES

from ..losses import softmax_focal


class ImageSemanticHead(nn.Module):
    """Backbone maps (N, C, h, w) -> class logits (N, 17, h, w); class 0 (empty) is never a pixel's label."""

    def __init__(self, dim: int):
        super().__init__()
        self.net = nn.Sequential(nn.Conv2d(dim, dim, 3, 1, 1, bias=False), nn.GroupNorm(min(8, dim), dim),
                                 nn.ReLU(inplace=True), nn.Conv2d(dim, NUM_CLASSES, 1))

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.net(feats)


def pixel_targets(semantic: torch.Tensor) -> torch.Tensor:
    """The renderer's classes (B, V, H, W) uint8 -> (B*V, H, W) long, with 0 (a surface of no class of ours) and
    255 ignored."""
    t = semantic.reshape(-1, *semantic.shape[-2:]).long()
    return torch.where(t == EMPTY, torch.full_like(t, IGNORE), t)


def _at_label_size(logits: torch.Tensor, semantic: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The logits (N, 17, h, w) bilinearly up-sampled to the labels' (B, V, H, W) size (as DeepLab trains at
    stride 8), and the labels as targets."""
    target = pixel_targets(semantic)
    return F.interpolate(logits.float(), size=target.shape[-2:], mode="bilinear", align_corners=False), target


def image_semantic_loss(logits: torch.Tensor, semantic: torch.Tensor,
                        class_weights: torch.Tensor | None = None) -> torch.Tensor:
    """Cross-entropy of the up-sampled logits over the labelled pixels; class_weights (17,) weigh each pixel by
    its class."""
    up, target = _at_label_size(logits, semantic)
    return softmax_focal(up, target, 0.0, class_weights)


@torch.no_grad()
def pixel_confusion(logits: torch.Tensor, semantic: torch.Tensor) -> torch.Tensor:
    """(17, 17) counts of (label, prediction) over the labelled pixels, for per-class 2D IoU."""
    up, target = _at_label_size(logits, semantic)
    pred = up.argmax(1)
    valid = target != IGNORE
    idx = target[valid] * NUM_CLASSES + pred[valid]
    return torch.bincount(idx, minlength=NUM_CLASSES ** 2).view(NUM_CLASSES, NUM_CLASSES)


@torch.no_grad()
def lift_image_classes(logits: torch.Tensor, batch: dict, specs) -> list:
    """The 2D head's classes of viewpoint 0 of a batch, voxelised by the views' depth: [Z,Y,X] uint8 per GridSpec
    (centred on the viewpoint), each cell holding depth points the majority of their predicted classes, the rest
    EMPTY (ver_sim.fusion.surface_occupancy, as diagnostics/depth_baseline.py with the rendered classes). No 3D
    inference: what the 2D head names of the visible surfaces, for evaluation only (numpy, on the CPU).

    logits (B*V, 17, h, w); batch: depth (B, V, H, W), intrinsic_cv / extrinsic_cv (B, V, ...), position (B, 3)."""
    from ver_sim.fusion import surface_occupancy, view_points

    depth = batch["depth"][0]
    v = depth.shape[0]
    up = F.interpolate(logits[:v].float(), size=depth.shape[-2:], mode="bilinear", align_corners=False)
    pred = (up[:, 1:].argmax(1) + 1).to(torch.uint8)          # class 0 (empty) is never a pixel's label
    views = {"depth": depth.float().cpu().numpy(), "semantic": pred.cpu().numpy(),
             "intrinsic_cv": batch["intrinsic_cv"][0].double().cpu().numpy(),
             "extrinsic_cv": batch["extrinsic_cv"][0].double().cpu().numpy()}
    pts, cls = view_points(views)
    centre = batch["position"][0].double().cpu().numpy()
    return [surface_occupancy(pts, cls, centre, spec) for spec in specs]
