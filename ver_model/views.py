"""The views agent's local branch: DUET's 2D inputs on the VER agent's memory, so that the representation is the only
change between the two agents (docs/design.md, "The views agent").

A views cache holds, for every viewpoint, one feature vector per rendered view, (V, C) float32, in the feature
cache's file format (ver_sim.dataset.FeatureCache) with its kind recorded:
- "views": the perception backbone's feature map of each view, average-pooled (the same trained weights that make
  the VER; ver_cli/export_views.py --ckpt);
- "views_oracle": the share of each view's pixels in each class 0..16 of its rendered segmentation (a pixel of a
  category outside our classes, 255, counts in the denominator and in no channel), the 2D counterpart of the
  oracle VER (ver_cli/export_views.py --oracle).
Every file also records the views' world headings and elevations (radians, the simulator's viewIndex order).

The local branch (`ViewsLocalHead`) follows DUET's local encoder (Chen et al. 2022, its LocalVPEncoder): a [STOP]
token, one token per navigable candidate (the feature of the view that faces it plus the angle features of the
candidate's own direction, DUET's candidate view features), and one token per view of the panorama (its feature plus
its direction), each with a token-type embedding; a cross-modal transformer over [E; tokens] (the VER agent's MLT, of
its depth); [STOP] + candidates scored by an MLP and normalised over the legal ones, in the place of Eq. (6)'s p2d.
The episodic memory receives, as the VER agent's receives Eq. (7)'s pillars, the mean of the panorama's view outputs
for the current node and each candidate's output for its node. Departures from DUET, named here: the angle features
are (sin, cos) of the heading relative to the agent and of the elevation (DUET repeats them 32 times); the panorama
keeps the views that candidates face (DUET drops them); the memory takes the text-conditioned outputs (DUET's map
takes its panorama encoder's, which the views agent has not: the VER agent has no such encoder either).
REVERIE: each candidate object is a token too, the feature of the view that faces the object's centre plus the VER
agent's box geometry features; its output is scored by the VER agent's object MLP.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from .state import MLT

VIEW_KINDS = ("views", "views_oracle")
VIEWS_VERSION = 1


def directions(heading: torch.Tensor, elevation: torch.Tensor) -> torch.Tensor:
    """Unit vectors (..., 3) in world axes of simulator headings (0 faces +y, positive turns right, towards +x) and
    elevations (positive up), radians."""
    ce = torch.cos(elevation)
    return torch.stack([torch.sin(heading) * ce, torch.cos(heading) * ce, torch.sin(elevation)], -1)


def bearing_elevation(offsets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World-axis offsets (..., 3) -> their simulator heading and elevation (radians); 0 and 0 at the origin."""
    flat = offsets[..., :2].norm(dim=-1)
    return torch.atan2(offsets[..., 0], offsets[..., 1]), torch.atan2(offsets[..., 2], flat)


def facing_views(offsets: torch.Tensor, view_dirs: torch.Tensor) -> torch.Tensor:
    """The view (B, N) long whose direction is nearest (largest cosine) to each offset (B, N, 3); view_dirs (V, 3)."""
    d = offsets / offsets.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    return (d @ view_dirs.T.to(d.dtype)).argmax(-1)


def angle_features(rel_heading: torch.Tensor, elevation: torch.Tensor) -> torch.Tensor:
    """DUET's angle features, once: (sin, cos) of the heading relative to the agent and of the elevation (..., 4)."""
    return torch.stack([torch.sin(rel_heading), torch.cos(rel_heading), torch.sin(elevation), torch.cos(elevation)], -1)


class ViewsLocalHead(nn.Module):
    """text (B, L, D), text_mask (B, L), view features (B, V, C) (standardised), the agent's heading (B,),
    the candidates' world offsets (B, N, 3) and mask (B, N); optionally object tokens (B, K, D) with their
    centres' offsets (B, K, 3) and mask (B, K)
    -> p2d (B, N+1) over [STOP] + candidates, the memory embeddings (B, N+1, D) of [current] + candidates,
       and the objects' outputs (B, K, D) (or None)."""

    STOP, CANDIDATE, VIEW, OBJECT = range(4)

    def __init__(self, feat_dim: int, dim: int, layers: int, heads: int, dropout: float,
                 view_headings: tuple[float, ...], view_elevations: tuple[float, ...]):
        super().__init__()
        self.proj = nn.Linear(feat_dim, dim)
        self.angle = nn.Linear(4, dim)
        self.token_type = nn.Embedding(4, dim)
        self.mlt = MLT(dim, layers, heads, 2 * dim, dropout)
        self.mlp = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, 1))
        h = torch.tensor(view_headings, dtype=torch.float32)
        e = torch.tensor(view_elevations, dtype=torch.float32)
        self.register_buffer("view_heading", h, persistent=False)
        self.register_buffer("view_elevation", e, persistent=False)
        self.register_buffer("view_dirs", directions(h, e), persistent=False)

    def forward(self, text, text_mask, feats, heading, cand_rel, cand_mask, obj_tok=None, obj_rel=None, obj_mask=None):
        b, v, _ = feats.shape
        x = self.proj(feats)                                                          # (B, V, D)
        tt = self.token_type.weight
        views = x + self.angle(angle_features(self.view_heading[None] - heading[:, None],
                                              self.view_elevation[None].expand(b, -1))) + tt[self.VIEW]
        n = cand_rel.shape[1]
        face = facing_views(cand_rel.float(), self.view_dirs)                         # (B, N)
        bear, elev = bearing_elevation(cand_rel.float())
        cands = (torch.gather(x, 1, face[..., None].expand(-1, -1, x.shape[-1]))
                 + self.angle(angle_features(bear - heading[:, None], elev)) + tt[self.CANDIDATE])
        stop = tt[self.STOP].expand(b, 1, -1)
        parts, masks = [stop, cands, views], [cand_mask.new_ones(b, 1), cand_mask, cand_mask.new_ones(b, v)]
        k = 0
        if obj_tok is not None:
            k = obj_tok.shape[1]
            oface = facing_views(obj_rel.float(), self.view_dirs)
            parts.append(torch.gather(x, 1, oface[..., None].expand(-1, -1, x.shape[-1])) + obj_tok + tt[self.OBJECT])
            masks.append(obj_mask)
        out = self.mlt(text, text_mask, torch.cat(parts, 1), torch.cat(masks, 1))
        valid = torch.cat([cand_mask.new_ones(b, 1), cand_mask], 1)
        p2d = self.mlp(out[:, : n + 1])[..., 0].float().masked_fill(~valid, float("-inf")).softmax(-1)
        emb = torch.cat([out[:, n + 1: n + 1 + v].mean(1, keepdim=True), out[:, 1: n + 1]], 1)
        return p2d, emb, (out[:, n + 1 + v:] if k else None)


# ---- the caches ---------------------------------------------------------------------------------------------------
def rig_angles(rig: dict) -> tuple[np.ndarray, np.ndarray]:
    """A recorded rig's (headings, elevations) (V,) in radians, in view-index order (ver_sim.geometry.view_angles)."""
    from ver_sim.geometry import view_angles

    return view_angles(int(rig["headings"]), tuple(np.deg2rad([float(e) for e in rig["elevations"]])))


def class_shares(semantic: np.ndarray, n_classes: int) -> np.ndarray:
    """semantic (V, H, W) class ids -> (V, n_classes) float32: each view's share of pixels in each class (ids at or
    above n_classes, 255 among them, count in the denominator only)."""
    v = semantic.shape[0]
    flat = semantic.reshape(v, -1).astype(np.int64)
    out = np.zeros((v, n_classes), np.float64)
    for i in range(v):
        ids = flat[i][flat[i] < n_classes]
        out[i] = np.bincount(ids, minlength=n_classes)[:n_classes]
    return (out / max(flat.shape[1], 1)).astype(np.float32)


@torch.no_grad()
def pooled_view_features(model, rgb: np.ndarray, depth: np.ndarray | None, device) -> np.ndarray:
    """The perception backbone's feature map of each view, average-pooled: rgb (V, H, W, 3) uint8, depth (V, H, W)
    -> (V, C) float32 (the maps `encode` lifts into the VER, before the lift)."""
    r = torch.from_numpy(np.ascontiguousarray(rgb))[None].to(device)
    d = None if depth is None else torch.from_numpy(np.ascontiguousarray(depth))[None].to(device)
    maps = model.view_maps(r, d)
    return maps.float().mean((2, 3)).cpu().numpy().astype(np.float32)


def check_views_config(cfg) -> None:
    """An AgentConfig of representation "views": the view directions given, and no option of the volume set."""
    n = len(cfg.view_headings)
    if n == 0 or n != len(cfg.view_elevations):
        raise ValueError(f"AgentConfig(representation='views') needs view_headings and view_elevations of the same "
                         f"length (the views of its cache), got {n} and {len(cfg.view_elevations)}")
    if not all(math.isfinite(a) for a in (*cfg.view_headings, *cfg.view_elevations)):
        raise ValueError("AgentConfig.view_headings and view_elevations must be finite (radians)")
    volume_only = {"local_scores": ("heatmap", cfg.local_scores), "view_cone": (0.0, cfg.view_cone),
                   "pillar_pool": ("mean", cfg.pillar_pool), "use_volume_state": (True, cfg.use_volume_state)}
    bad = [k for k, (default, got) in volume_only.items() if got != default]
    if bad:
        raise ValueError(f"AgentConfig: {', '.join(bad)} are options of the volume; a views agent "
                         "(representation='views') has none: leave them at their defaults")
