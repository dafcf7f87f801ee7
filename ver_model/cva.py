"""Cross-view deformable attention (CVA): volume queries sample the 2D features of the views they hit.

Supplementary "Environment Encoder", Eq. (CVA) and (DA), after BEVFormer's spatial cross-attention
(reference/perception.md §1): each query's reference point(s) are projected into every view with
`intrinsic_cv` and `extrinsic_cv`; a query attends only to the views it hits; per head it samples S
learned offsets around its reference point with bilinear interpolation (`grid_sample`) and mixes
them with learned softmax weights; the result is the mean over the views hit. Pure PyTorch; in
training the per-view samples are recomputed in the backward pass rather than stored (the copy that
made this layer need more memory than a fused dense-attention kernel, benchmarks/RESULTS.md).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.checkpoint import checkpoint


def volume_frame_extrinsics(extrinsic: torch.Tensor, position: torch.Tensor) -> torch.Tensor:
    """World -> camera extrinsics [B, V, 3, 4] turned into volume -> camera ones.

    The volume frame is the world frame moved to the viewpoint position p (DESIGN.md): X_world =
    X_vol + p, so E_vol = [R | t + R p]. This is the one place the offset is handled.
    """
    r, t = extrinsic[..., :3], extrinsic[..., 3]
    return torch.cat([r, (t + (r @ position[:, None, :, None])[..., 0])[..., None]], dim=-1)


def project(points: torch.Tensor, intrinsic: torch.Tensor, extrinsic_vol: torch.Tensor, image_hw: tuple[int, int],
            eps: float = 1e-5) -> tuple[torch.Tensor, torch.Tensor]:
    """Project volume-frame points [N, A, 3] into every view.

    Returns uv [B, V, N, A, 2] normalised to [0, 1] (u = (col + 0.5) / W at pixel centres, as
    `grid_sample` with align_corners=False reads it) and mask [B, V, N, A]: in front of the camera and
    inside the image.
    """
    h, w = image_hw
    cam = torch.einsum("bvij,naj->bvnai", extrinsic_vol[..., :3], points) + extrinsic_vol[..., None, None, :, 3]
    z = cam[..., 2]
    pix = torch.einsum("bvij,bvnaj->bvnai", intrinsic, cam)
    uv = pix[..., :2] / z.clamp(min=eps)[..., None]
    uv = uv / torch.tensor([w, h], dtype=uv.dtype, device=uv.device)
    mask = (z > eps) & (uv[..., 0] > 0) & (uv[..., 0] < 1) & (uv[..., 1] > 0) & (uv[..., 1] < 1)
    return torch.nan_to_num(uv), mask


class CrossViewAttention(nn.Module):
    """query (B, N, C), query_pos (B, N, C), feats (B, V, C, h, w), uv (B, V, N, A, 2), mask (B, V, N, A)
    -> (B, N, C): query + dropout(proj(mean over hit views of the deformable samples)).

    A query that hits no view gets no attention update (only its residual)."""

    def __init__(self, dim: int, heads: int = 8, points: int = 6, anchors: int = 1, dropout: float = 0.1,
                 chunk: int = 8192, train_chunk: int = 256):
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} must be divisible by heads {heads}")
        self.dim, self.heads, self.points, self.anchors = dim, heads, points, anchors
        # queries sampled at once per view: in training small blocks, each recomputed in the backward pass, keep
        # the live memory and the allocator's high-water mark low (benchmarks/RESULTS.md, CVA memory)
        self.chunk, self.train_chunk = chunk, train_chunk
        self.sampling_offsets = nn.Linear(dim, heads * anchors * points * 2)
        self.attention_weights = nn.Linear(dim, heads * anchors * points)
        self.value_proj = nn.Linear(dim, dim)
        self.output_proj = nn.Linear(dim, dim)
        self.dropout = nn.Dropout(dropout)
        self._reset()

    def _reset(self):
        # BEVFormer / Deformable DETR initialisation: offsets start on a ring, one direction per head
        nn.init.zeros_(self.sampling_offsets.weight)
        theta = torch.arange(self.heads, dtype=torch.float32) * (2 * math.pi / self.heads)
        grid = torch.stack([theta.cos(), theta.sin()], -1)
        grid = (grid / grid.abs().max(-1, keepdim=True)[0]).view(self.heads, 1, 1, 2).repeat(1, self.anchors, self.points, 1)
        for i in range(self.points):
            grid[:, :, i, :] *= i + 1
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(grid.reshape(-1))
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        nn.init.xavier_uniform_(self.value_proj.weight)
        nn.init.zeros_(self.value_proj.bias)
        nn.init.xavier_uniform_(self.output_proj.weight)
        nn.init.zeros_(self.output_proj.bias)

    def forward(self, query, query_pos, feats, uv, mask):
        b, n, c = query.shape
        v, fh, fw = feats.shape[1], feats.shape[3], feats.shape[4]
        hd, d = self.heads, c // self.heads
        ap = self.anchors * self.points
        q = query if query_pos is None else query + query_pos
        value = self.value_proj(feats.permute(0, 1, 3, 4, 2))                        # (B, V, h, w, C)
        value = value.view(b, v, fh, fw, hd, d).permute(0, 1, 4, 5, 2, 3).reshape(b * v * hd, d, fh, fw)
        # offsets and weights depend on the query alone: computed once per query, not once per view it hits
        norm = torch.tensor([fw, fh], dtype=q.dtype, device=q.device)
        off = self.sampling_offsets(q).view(b, n, hd, self.anchors, self.points, 2) / norm
        att = self.attention_weights(q).view(b, n, hd, ap).softmax(-1)
        hit = mask.any(-1)                                                           # (B, V, N)
        slots = query.new_zeros(b, n, c)
        count = hit.sum(1)                                                           # (B, N)
        # queries are re-batched per view: only the hit ones are sampled (the views they do not hit cost nothing)
        lens = hit.sum(-1)                                                           # (B, V)
        max_len = int(lens.max()) if hit.numel() else 0
        order_all = torch.argsort((~hit).to(torch.int8), dim=-1, stable=True)       # hit queries first
        recompute = torch.is_grad_enabled() and self.training
        chunk = self.chunk if not recompute else self.train_chunk
        for start in range(0, max_len, chunk):
            stop = min(max_len, start + chunk)
            order = order_all[..., start:stop]
            valid = torch.arange(start, stop, device=q.device)[None, None] < lens[..., None]     # (B, V, L)
            args = (value, uv, off, att, order, valid)
            # the per-view samples (B*V*heads, d, L, A*P) are the largest tensor of the layer: in training they
            # are recomputed in the backward pass instead of kept (activation checkpointing of this block)
            out = checkpoint(self._sample, *args, use_reentrant=False) if recompute else self._sample(*args)
            # in place: a new (B, N, C) sum per block would be the layer's largest allocation, once per block
            slots.scatter_add_(1, order.reshape(b, v * order.shape[-1])[..., None].expand(-1, -1, c),
                               out.reshape(b, -1, c))
        slots = slots / count.clamp(min=1)[..., None]
        upd = self.dropout(self.output_proj(slots)) * (count > 0)[..., None]
        return query + upd

    def _sample(self, value, uv, off, att, order, valid):
        """The deformable samples of the queries `order` (B, V, L) in their views, weighted and summed over
        the points: (B, V, L, C), zero where not `valid`."""
        b, v, L = order.shape
        hd, ap = self.heads, self.anchors * self.points
        d = value.shape[1]
        ref = torch.gather(uv, 2, order[..., None, None].expand(-1, -1, -1, self.anchors, 2))        # (B, V, L, A, 2)
        idx = order.reshape(b, v * L)
        o = torch.gather(off.flatten(2), 1, idx[..., None].expand(-1, -1, off[0, 0].numel()))
        o = o.view(b, v, L, hd, self.anchors, self.points, 2)
        w = torch.gather(att.flatten(2), 1, idx[..., None].expand(-1, -1, hd * ap)).view(b, v, L, hd, ap)
        loc = ref[:, :, :, None, :, None, :] + o                                     # (B, V, L, heads, A, P, 2)
        grid = (2 * loc - 1).permute(0, 1, 3, 2, 4, 5, 6).reshape(b * v * hd, L, ap, 2)
        smp = F.grid_sample(value, grid, mode="bilinear", padding_mode="zeros", align_corners=False)  # (BVh, d, L, AP)
        w = w.permute(0, 1, 3, 2, 4).reshape(b * v * hd, 1, L, ap)
        # a multiply and a sum over the points: einsum would run this as B*V*heads*L matrix products of (d, P) x (P, 1)
        out = (smp * w).sum(-1).view(b, v, hd, d, L).permute(0, 1, 4, 2, 3).reshape(b, v, L, hd * d)
        return out * valid[..., None]
