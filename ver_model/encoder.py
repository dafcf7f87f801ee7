"""The VER environment encoder (§3.1): volume queries, L CVA layers, M coarse-to-fine levels.

Eq. (1): F3d(x, y, z) = CVA(Q(x, y, z), F2d). Eq. (2): F3d(m) = up(F3d(m-1)), each up-sampling a 3D
deconvolution followed by CVA against the 2D features again (the paper), supervised at every level.
`upsample="trilinear"` and `"none"` are the ablations of table_coarse2fine: trilinear interpolation
instead of the deconvolution, or no coarse-to-fine at all (queries at the finest resolution, coarser
levels pooled from it).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ver_sim.categories import NUM_CLASSES

from .cva import CrossViewAttention, depth_cue, lift_weights, project, surface_lift, surface_offsets


def level_shapes(cfg) -> list[tuple[int, int, int]]:
    """(Z, Y, X) of each output level, coarse to fine: the query grid times 2^m, m = 0..M."""
    z, y, x = cfg.queries
    return [(z * 2 ** m, y * 2 ** m, x * 2 ** m) for m in range(cfg.levels + 1)]


def cell_centres(shape, lo, hi, anchors: int = 1) -> torch.Tensor:
    """Reference points [Z*Y*X, A, 3] (volume frame, metres), z-major like the label arrays [Z, Y, X];
    A anchors spread along z inside each cell (one: the cell centre)."""
    nz, ny, nx = shape
    axes = [lo[i] + (torch.arange(n, dtype=torch.float32) + 0.5) * (hi[i] - lo[i]) / n for i, n in enumerate((nx, ny, nz))]
    z, y, x = torch.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    pts = torch.stack([x, y, z], -1).reshape(-1, 1, 3).repeat(1, anchors, 1)
    if anchors > 1:
        dz = (hi[2] - lo[2]) / nz
        pts[..., 2] += (torch.linspace(-0.5, 0.5, anchors + 2)[1:-1] * dz)[None]
    return pts


class CVALayer(nn.Module):
    """(cross_attn, norm, ffn, norm), as BEVFormer's encoder layer without temporal self-attention."""

    def __init__(self, cfg):
        super().__init__()
        self.attn = CrossViewAttention(cfg.dim, cfg.heads, cfg.points, cfg.anchors, cfg.dropout,
                                       offsets=cfg.cva_offsets)
        self.norm1 = nn.LayerNorm(cfg.dim)
        self.ffn = nn.Sequential(nn.Linear(cfg.dim, cfg.ffn_dim), nn.ReLU(inplace=True), nn.Dropout(cfg.dropout),
                                 nn.Linear(cfg.ffn_dim, cfg.dim))
        self.norm2 = nn.LayerNorm(cfg.dim)

    def forward(self, x, pos, feats, uv, mask):
        x = self.norm1(self.attn(x, pos, feats, uv, mask))
        return self.norm2(x + self.ffn(x))


class VolumeContext(nn.Module):
    """SurroundOcc's OccLayer convolution (reference/perception.md §1, conv_num = 2): two [Conv3d 3x3x3 without
    bias, GroupNorm(16), ReLU], added to the volume (B, C, Z, Y, X). model.volume_context: without it no cell of
    our volume sees its neighbours (CVA reads the views per query, the k = 2, stride-2 deconvolution maps each cell
    to its own 8 children), so a cell no view reaches cannot be completed from the wall or floor beside it; two of
    these give each cell its 5x5x5 neighbourhood (4 m across at the 0.8 m level)."""

    def __init__(self, dim: int):
        super().__init__()
        layers = []
        for _ in range(2):
            layers += [nn.Conv3d(dim, dim, 3, padding=1, bias=False), nn.GroupNorm(math.gcd(16, dim), dim),
                       nn.ReLU(inplace=True)]
        self.body = nn.Sequential(*layers)

    def forward(self, vol: torch.Tensor) -> torch.Tensor:
        return vol + self.body(vol)


class PositionEmbedding(nn.Module):
    """A learned embedding of the normalised cell centre (B, N, C)."""

    def __init__(self, dim: int, lo, hi):
        super().__init__()
        self.register_buffer("lo", torch.tensor(lo, dtype=torch.float32), persistent=False)
        self.register_buffer("hi", torch.tensor(hi, dtype=torch.float32), persistent=False)
        self.mlp = nn.Sequential(nn.Linear(3, dim), nn.ReLU(inplace=True), nn.Linear(dim, dim))

    def forward(self, pts: torch.Tensor) -> torch.Tensor:
        return self.mlp((pts[:, 0] - self.lo) / (self.hi - self.lo))[None]


class VEREncoder(nn.Module):
    """feats (B, V, C, h, w), intrinsic (B, V, 3, 3), extrinsic_vol (B, V, 3, 4), image (H, W)
    -> [F3d(0), ..., F3d(M)], each (B, C, Z_m, Y_m, X_m), coarse to fine."""

    def __init__(self, cfg):
        super().__init__()
        if cfg.upsample not in ("deconv", "trilinear", "none"):
            raise ValueError(f"model.upsample must be deconv, trilinear or none, got {cfg.upsample!r}")
        self.cfg = cfg
        self.shapes = level_shapes(cfg)
        first = self.shapes[-1] if cfg.upsample == "none" else self.shapes[0]
        n0 = first[0] * first[1] * first[2]
        self.query = nn.Parameter(torch.randn(n0, cfg.dim) * 0.02)
        self.pos = PositionEmbedding(cfg.dim, cfg.lo, cfg.hi)
        for m, shape in enumerate(self.shapes):
            self.register_buffer(f"ref{m}", cell_centres(shape, cfg.lo, cfg.hi, cfg.anchors), persistent=False)
        self.layers = nn.ModuleList(CVALayer(cfg) for _ in range(cfg.cva_layers))
        # model.depth_cue: the depth maps' verdict on each cell, embedded and added to its content at every level
        self.cue = (nn.Sequential(nn.Linear(5, cfg.dim), nn.ReLU(inplace=True), nn.Linear(cfg.dim, cfg.dim))
                    if cfg.depth_cue else None)
        # model.surface_lift: the image feature where the views' depth puts a surface in the cell, projected and added
        self.lift = nn.Linear(cfg.dim, cfg.dim) if cfg.surface_lift else None
        # model.semantic_lift: the same lift of the 2D head's class probabilities (what the views name each surface)
        self.sem_lift = nn.Linear(NUM_CLASSES, cfg.dim) if cfg.semantic_lift else None
        if not 0 <= cfg.volume_context <= cfg.levels + 1:
            raise ValueError(f"model.volume_context must be 0..{cfg.levels + 1} (levels to give the 3D convolution, "
                             f"from the coarsest), got {cfg.volume_context!r}")
        # level m has one where m < volume_context and the CVA computes it (upsample=none: the finest alone, so
        # none below it: no parameters that nothing uses)
        computed = range(cfg.levels + 1) if cfg.upsample != "none" else [cfg.levels]
        self.context = nn.ModuleDict({str(m): VolumeContext(cfg.dim) for m in computed if m < cfg.volume_context})
        self.ups = nn.ModuleList()
        self.refine = nn.ModuleList()
        if cfg.upsample != "none":
            for _ in range(cfg.levels):
                if cfg.upsample == "deconv":
                    up = nn.ConvTranspose3d(cfg.dim, cfg.dim, 2, stride=2)
                else:
                    up = nn.Sequential(nn.Upsample(scale_factor=2, mode="trilinear", align_corners=False),
                                       nn.Conv3d(cfg.dim, cfg.dim, 1))
                self.ups.append(nn.Sequential(up, nn.GroupNorm(min(8, cfg.dim), cfg.dim), nn.ReLU(inplace=True)))
                self.refine.append(CVALayer(cfg) if cfg.cva_after_upsample else nn.Identity())

    def _with_context(self, m, vol):
        """model.volume_context: level m's volume after SurroundOcc's 3D convolution, where it has one."""
        return self.context[str(m)](vol) if str(m) in self.context else vol

    def _tokens_to_volume(self, x, shape):
        b, n, c = x.shape
        return x.transpose(1, 2).reshape(b, c, *shape)

    def _project(self, m, intrinsic, extrinsic_vol, image_hw, depth, feats, sem=None):
        """Level m's reference points in every view: uv, mask, and what the depth maps add to its cells (B, N, C): the
        embedded depth cue (model.depth_cue), the projected surface lift of the features (model.surface_lift) and
        of the 2D head's class probabilities `sem` (B, V, 17, h, w) (model.semantic_lift), or 0 without any."""
        ref = getattr(self, f"ref{m}")
        if self.cue is None and self.lift is None and self.sem_lift is None:
            return (*project(ref, intrinsic, extrinsic_vol, image_hw), 0)
        if depth is None:
            name = "depth_cue" if self.cue is not None else "surface_lift" if self.lift is not None else "semantic_lift"
            raise ValueError(f"model.{name}: this model reads the depth of every view (batch['depth'])")
        if self.sem_lift is not None and sem is None:
            raise ValueError("model.semantic_lift: the encoder needs the 2D head's class probabilities (sem)")
        uv, mask, z = project(ref, intrinsic, extrinsic_vol, image_hw, with_depth=True)
        cell = (self.cfg.hi[0] - self.cfg.lo[0]) / self.shapes[m][2]
        seen, s = surface_offsets(z, uv, mask, depth, cell)                          # read once for both
        add = 0
        if self.cue is not None:
            add = self.cue(depth_cue(seen, s).to(self.query.dtype))
        if self.lift is not None or self.sem_lift is not None:
            plan = lift_weights(uv, seen, s, feats.shape[-2:])                      # one gather plan for both lifts
            if self.lift is not None:
                add = add + self.lift(surface_lift(feats, uv, seen, s, weights=plan))
            if self.sem_lift is not None:
                add = add + self.sem_lift(surface_lift(sem, uv, seen, s, weights=plan))
        return uv, mask, add

    def forward(self, feats, intrinsic, extrinsic_vol, image_hw, max_level: int | None = None, depth=None, sem=None):
        """max_level: stop after that level (e.g. 0 for the query grid alone, as the feature export does);
        depth (B, V, H, W): the views' depth maps, read with model.depth_cue, surface_lift and semantic_lift;
        sem (B, V, 17, h, w): the 2D head's class probabilities, read with model.semantic_lift."""
        b = feats.shape[0]
        cfg = self.cfg
        m0 = len(self.shapes) - 1 if cfg.upsample == "none" else 0
        ref = getattr(self, f"ref{m0}")
        uv, mask, cue = self._project(m0, intrinsic, extrinsic_vol, image_hw, depth, feats, sem)
        pos = self.pos(ref)
        x = self.query[None].expand(b, -1, -1) + cue
        for layer in self.layers:
            x = layer(x, pos, feats, uv, mask)
        vol = self._with_context(m0, self._tokens_to_volume(x, self.shapes[m0]))
        if cfg.upsample == "none":
            outs = [vol]
            for _ in range(cfg.levels):                 # coarser levels pooled from the finest
                outs.insert(0, F.avg_pool3d(outs[0], 2))
            return outs
        outs = [vol]
        for m, (up, refine) in enumerate(zip(self.ups, self.refine), start=1):
            if max_level is not None and m > max_level:
                break
            vol = up(vol)                                                            # Eq. (2)
            if isinstance(refine, CVALayer):
                ref = getattr(self, f"ref{m}")
                uv, mask, cue = self._project(m, intrinsic, extrinsic_vol, image_hw, depth, feats, sem)
                t = vol.flatten(2).transpose(1, 2) + cue
                vol = self._tokens_to_volume(refine(t, self.pos(ref), feats, uv, mask), self.shapes[m])
            vol = self._with_context(m, vol)
            outs.append(vol)
        return outs
