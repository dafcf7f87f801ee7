"""Cross-view deformable attention (CVA): volume queries sample the 2D features of the views they hit.

Supplementary "Environment Encoder", Eq. (CVA) and (DA), after BEVFormer's spatial cross-attention
(reference/perception.md §1): each query's reference point(s) are projected into every view with
`intrinsic_cv` and `extrinsic_cv`; a query attends only to the views it hits; per head it samples S
learned offsets around its reference point with bilinear interpolation (`grid_sample`) and mixes
them with learned softmax weights; the result is the mean over the views hit. Pure PyTorch, with
its own backward pass (`DeformableSum`): the per-view samples are recomputed group by group rather
than stored, so that training needs no more memory than a fused dense-attention kernel
(docs/notebook/RESULTS.md, CVA memory).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def volume_frame_extrinsics(extrinsic: torch.Tensor, position: torch.Tensor) -> torch.Tensor:
    """World -> camera extrinsics [B, V, 3, 4] turned into volume -> camera ones.

    The volume frame is the world frame moved to the viewpoint position p (docs/design.md, "The volume
    and its grids"): X_world =
    X_vol + p, so E_vol = [R | t + R p]. This is the one place the offset is handled.
    """
    r, t = extrinsic[..., :3], extrinsic[..., 3]
    return torch.cat([r, (t + (r @ position[:, None, :, None])[..., 0])[..., None]], dim=-1)


def project(points: torch.Tensor, intrinsic: torch.Tensor, extrinsic_vol: torch.Tensor, image_hw: tuple[int, int],
            eps: float = 1e-5, with_depth: bool = False):
    """Project volume-frame points [N, A, 3] into every view.

    Returns uv [B, V, N, A, 2] normalised to [0, 1] (u = (col + 0.5) / W at pixel centres, as
    `grid_sample` with align_corners=False reads it) and mask [B, V, N, A]: in front of the camera and
    inside the image; with_depth: also each point's camera z [B, V, N, A] (metres).
    """
    h, w = image_hw
    cam = torch.einsum("bvij,naj->bvnai", extrinsic_vol[..., :3], points) + extrinsic_vol[..., None, None, :, 3]
    z = cam[..., 2]
    pix = torch.einsum("bvij,bvnaj->bvnai", intrinsic, cam)
    uv = pix[..., :2] / z.clamp(min=eps)[..., None]
    uv = uv / torch.tensor([w, h], dtype=uv.dtype, device=uv.device)
    mask = (z > eps) & (uv[..., 0] > 0) & (uv[..., 0] < 1) & (uv[..., 1] > 0) & (uv[..., 1] < 1)
    return (torch.nan_to_num(uv), mask, z) if with_depth else (torch.nan_to_num(uv), mask)


def surface_offsets(z: torch.Tensor, uv: torch.Tensor, mask: torch.Tensor, depth: torch.Tensor, cell: float):
    """Where each reference point lies against the surface each view sees, the input of `depth_cue` and
    `surface_lift`: (seen, s), both [B, V, N, A].

    z / uv / mask [B, V, N, A] from `project(..., with_depth=True)` (camera z of the reference points, metres),
    depth [B, V, H, W] metres along the camera z (0: no hit). seen: the view sees the point and its pixel has a
    depth. s = (d - z) / cell is the rendered depth d at the point's pixel (nearest) less the point's own depth z,
    in cells of this level: s > 0 in front of the surface (seen as free), s < 0 behind it (occluded); nan where not
    seen. Nothing here needs a gradient: the depth is an input.
    """
    b, v, n, a = mask.shape
    h, w = depth.shape[-2:]
    with torch.no_grad():
        grid = (2 * uv - 1).reshape(b * v, n * a, 1, 2).to(depth.dtype)
        d = F.grid_sample(depth.reshape(b * v, 1, h, w), grid, mode="nearest", align_corners=False).view(b, v, n, a)
        seen = mask & (d > 0)
        return seen, torch.where(seen, (d - z) / cell, torch.nan)


def depth_cue(seen: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Where each cell lies against the surface the views see: (B, N, 5), a departure from the paper (its encoder
    reads RGB alone; `model.depth_cue`).

    seen / s [B, V, N, A] from `surface_offsets`. Averaged over the views and anchors that see the cell:
    clamp(s, -3, 3) / 3, exp(-s^2 / 2) (on the surface), [s > 1] (free), [s < -1] (behind); last, whether any view
    sees it. These are what a fusion of the depth maps knows (ver_sim.fusion.visibility) and what the CVA could only
    infer by comparing the position embedding with a depth feature: a cell of the finest level is 3 cm of depth
    against 0.2 m of cell (docs/notebook/RESULTS.md, "Why objects are not learned").
    """
    with torch.no_grad():
        count = seen.sum((1, 3))                                                     # (B, N)
        parts = [s.clamp(-3, 3) / 3, torch.exp(-0.5 * s.square()), s > 1, s < -1]   # nan compares False
        sums = [p.to(s.dtype).nan_to_num_(0.0).sum((1, 3)) for p in parts]
        cue = torch.stack(sums + [(count > 0).to(s.dtype)], -1)
        cue[..., :4] /= count.clamp(min=1)[..., None]
        return cue


def surface_lift(feats: torch.Tensor, uv: torch.Tensor, seen: torch.Tensor, s: torch.Tensor,
                 band: float = 3.0, weights: tuple | None = None) -> torch.Tensor:
    """Each cell's image feature where the views' depth puts a surface in it: (B, N, C), a departure from the paper
    (`model.surface_lift`; its encoder reads RGB alone and the CVA samples every cell along a ray alike).

    feats (B, V, C, h, w) the backbone's feature maps; uv [B, V, N, A, 2] from `project`; seen / s from
    `surface_offsets`. Per view and anchor that sees the cell, the feature at its pixel (bilinear, as `grid_sample`
    with zero padding and align_corners=False) weighted by exp(-s^2 / 2), averaged over the views and anchors that
    see the cell (the cue's mean): a cell on a surface gets what the images show of that surface, a cell in front of
    or behind it about nothing. All the cameras of a viewpoint share its centre, so the CVA gives every cell along a
    ray the same sample; this is the product of the cue's exp(-s^2 / 2) with that sample, which the CVA and the
    cell's MLP would otherwise have to learn (docs/notebook/RESULTS.md, "The surface lift"). BEVDepth and Lift-Splat
    lift features the same way with a predicted depth; here the depth is rendered. Only (view, anchor, cell) triples
    with |s| < band are gathered: the rest weigh under exp(-band^2 / 2).
    weights: `lift_weights(...)` of the same points and map size, to lift several maps with one gather plan.
    """
    b, v, c, fh, fw = feats.shape
    idx, coef, dst = lift_weights(uv, seen, s, (fh, fw), band) if weights is None else weights
    table = feats.permute(0, 1, 3, 4, 2).reshape(b * v * fh * fw, c)
    acc = torch.promote_types(feats.dtype, torch.float32)                          # bf16 under autocast: sum in fp32
    vals = table.index_select(0, idx).to(acc) * coef[:, None].to(acc)
    out = torch.zeros(b * seen.shape[2], c, dtype=acc, device=feats.device).index_add(0, dst, vals)
    return out.view(b, seen.shape[2], c).to(feats.dtype)


def lift_weights(uv: torch.Tensor, seen: torch.Tensor, s: torch.Tensor, map_hw: tuple[int, int], band: float = 3.0):
    """The gather plan of `surface_lift` for feature maps of size map_hw: (idx, coef, dst), the flat (b, v, y, x)
    index of every bilinear corner of every (view, anchor, cell) triple with |s| < band, its weight (exp(-s^2 / 2)
    over the cell's seeing count, times the bilinear weight, 0 outside the map) and the flat (b, cell) it adds to."""
    b, v, n, _ = seen.shape
    fh, fw = map_hw
    with torch.no_grad():
        count = seen.sum((1, 3)).clamp(min=1)                                       # (B, N), as depth_cue
        bi, vi, ni, ai = (s.abs() < band).nonzero(as_tuple=True)                    # nan (not seen) compares False
        weight = torch.exp(-0.5 * s[bi, vi, ni, ai].square()) / count[bi, ni]
        px = uv[bi, vi, ni, ai] * torch.tensor([fw, fh], dtype=uv.dtype, device=uv.device) - 0.5   # feature pixels
        p0 = px.floor()
        frac = px - p0
        idx, coef = [], []
        for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):                            # the four bilinear corners
            x, y = p0[:, 0].long() + dx, p0[:, 1].long() + dy
            inside = (x >= 0) & (x < fw) & (y >= 0) & (y < fh)                     # outside: zero padding
            wx = frac[:, 0] if dx else 1 - frac[:, 0]
            wy = frac[:, 1] if dy else 1 - frac[:, 1]
            idx.append(((bi * v + vi) * fh + y.clamp(0, fh - 1)) * fw + x.clamp(0, fw - 1))
            coef.append(weight * wx * wy * inside)
        return torch.cat(idx), torch.cat(coef), (bi * n + ni).repeat(4)


def init_projections(attention_weights: nn.Linear, value: nn.Linear, output: nn.Linear) -> None:
    """Deformable DETR's initialisation of a deformable attention's other projections: uniform weights over the
    samples at the start (zero logits), Xavier value and output projections without bias."""
    nn.init.zeros_(attention_weights.weight)
    nn.init.zeros_(attention_weights.bias)
    for lin in (value, output):
        nn.init.xavier_uniform_(lin.weight)
        nn.init.zeros_(lin.bias)


class CrossViewAttention(nn.Module):
    """query (B, N, C), query_pos (B, N, C), feats (B, V, C, h, w), uv (B, V, N, A, 2), mask (B, V, N, A)
    -> (B, N, C): query + dropout(proj(mean over hit views of the deformable samples)).

    A query that hits no view gets no attention update (only its residual)."""

    def __init__(self, dim: int, heads: int = 8, points: int = 6, anchors: int = 1, dropout: float = 0.1,
                 chunk: int = 8192, train_chunk: int = 2048, offsets: str = "query"):
        super().__init__()
        if offsets not in ("query", "group"):
            raise ValueError(f"offsets must be 'query' or 'group', got {offsets!r}")
        # query: the offsets and weights computed once per query, kept with their gradients (the faster);
        # group: computed again per query-view pair inside each group, nothing per query kept (the smaller)
        self.offsets = offsets
        if dim % heads:
            raise ValueError(f"dim {dim} must be divisible by heads {heads}")
        self.dim, self.heads, self.points, self.anchors = dim, heads, points, anchors
        # query-view pairs sampled at once: in training small groups, each sampled again in the backward pass, keep
        # the live memory and the allocator's high-water mark low (docs/notebook/RESULTS.md, CVA memory)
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
        init_projections(self.attention_weights, self.value_proj, self.output_proj)

    def forward(self, query, query_pos, feats, uv, mask):
        b, n, c = query.shape
        v, fh, fw = feats.shape[1], feats.shape[3], feats.shape[4]
        hd = self.heads
        q = query if query_pos is None else query + query_pos
        # the value projection as one matrix product over the channel axis of (B*V, C, h*w): its output is already
        # grid_sample's (B*V*heads, d, h, w) layout, so neither the input nor the output is permuted into a copy
        x = feats.reshape(b * v, c, fh * fw)
        value = torch.baddbmm(self.value_proj.bias[None, :, None], self.value_proj.weight.expand(b * v, c, c), x)
        value = value.view(b * v * hd, c // hd, fh, fw)
        hit = mask.any(-1)                                                           # (B, V, N)
        count = hit.sum(1)                                                           # (B, N)
        # queries are re-batched per view: only the hit ones are sampled (the views they do not hit cost nothing);
        # int32, half the memory of argsort's int64 (B*V*N entries, 2 M at 16x60x60 and 36 views)
        lens = hit.sum(-1)                                                           # (B, V)
        order = torch.argsort((~hit).to(torch.int8), dim=-1, stable=True).to(torch.int32)   # hit queries first
        if self.offsets == "query":
            # offsets and weights depend on the query alone: computed once per query, not once per view it hits
            norm = torch.tensor([fw, fh], dtype=q.dtype, device=q.device)
            off = self.sampling_offsets(q).view(b, n, hd, self.anchors, self.points, 2) / norm
            att = self.attention_weights(q).view(b, n, hd, self.anchors * self.points).softmax(-1)
            inputs = (off, att, None, None, None, None, None)
        else:
            # computed inside, group by group, from the queries: no (B, N, heads, A, P, 2) tensor and its gradient
            # stay alive (docs/notebook/RESULTS.md, "The CVA's offsets and weights inside its groups")
            inputs = (None, None, q, self.sampling_offsets.weight, self.sampling_offsets.bias,
                      self.attention_weights.weight, self.attention_weights.bias)
        grad = torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in (value, uv, *inputs))
        chunk = self.train_chunk if grad else self.chunk
        slots = DeformableSum.apply(value, uv, *inputs, order, lens, (hd, self.anchors, self.points), chunk)
        slots = slots.to(q.dtype) / count.clamp(min=1)[..., None]
        upd = self.dropout(self.output_proj(slots)) * (count > 0)[..., None]
        return query + upd


def _groups(lens: list[int], budget: int) -> list[tuple[int, int, int]]:
    """Consecutive (batch, view) rows in groups (first, stop, longest) whose padded size rows x longest is at most
    `budget` query-view pairs (a row longer than the budget is a group of its own); empty rows are skipped."""
    groups, first, longest = [], None, 0
    for r, n in enumerate(lens + [0]):
        if first is not None and (n == 0 or (r - first + 1) * max(longest, n) > budget):
            groups.append((first, r, longest))
            first, longest = None, 0
        if n and r < len(lens):
            first = r if first is None else first
            longest = max(longest, n)
    return groups


def _rows(uv, off, att, q, lin, order, lens, group, shape, norm):
    """For the rows first..stop of a group: the sampling grid (rows*heads, L, A*P, 2), the weights (rows*heads, 1, L,
    A*P), the flat (batch, query) index (rows*L) of each sample and the flat (batch, view, query) index of its
    reference point, validity (rows, L), and what the backward pass needs again: the queries (rows*L, C) (None when
    the offsets are given) and the weights before their permutation (rows, L, heads, A*P).

    The offsets and weights are gathered from `off` / `att` (computed once per query) or, where those are None,
    computed here per query-view pair from the queries q with the two linear maps `lin` = (W_off, b_off, W_att, b_att):
    a (rows*L, C) x (C, heads*A*P*3) product instead of (B, N, heads, A, P, 2) and (B, N, heads, A*P) tensors that
    stay alive with their gradients until the backward pass ends."""
    hd, anchors, points = shape
    first, stop, L = group
    b, v, n = order.shape
    rows = stop - first
    ap = anchors * points
    o_ = order.view(b * v, n)[first:stop, :L].long()                                 # (rows, L)
    valid = torch.arange(L, device=order.device)[None] < lens.view(-1)[first:stop, None]
    r = torch.arange(first, stop, device=order.device)[:, None]
    q_idx = ((r // v) * n + o_).reshape(-1)                                          # into (B*N)
    p_idx = (r * n + o_).reshape(-1)                                                 # into (B*V*N)
    ref = uv.reshape(b * v * n, anchors, 2).index_select(0, p_idx).view(rows, L, anchors, 2)
    if off is not None:
        q_rows = None
        o = off.reshape(b * n, -1).index_select(0, q_idx).view(rows, L, hd, anchors, points, 2)
        att = att.reshape(b * n, -1).index_select(0, q_idx).view(rows, L, hd, ap)
    else:
        q_rows = q.reshape(b * n, -1).index_select(0, q_idx)                         # (rows*L, C)
        o = F.linear(q_rows, lin[0], lin[1]).view(rows, L, hd, anchors, points, 2) / norm
        att = F.linear(q_rows, lin[2], lin[3]).view(rows, L, hd, ap).softmax(-1)
    loc = ref[:, :, None, :, None, :] + o                                            # (rows, L, heads, A, P, 2)
    grid = (2 * loc - 1).permute(0, 2, 1, 3, 4, 5).reshape(rows * hd, L, ap, 2)
    w = att.permute(0, 2, 1, 3).reshape(rows * hd, 1, L, ap)
    return grid, w, q_idx, p_idx, valid, q_rows, att


class DeformableSum(torch.autograd.Function):
    """Per query, the sum over the views it hits of its attention-weighted deformable samples: (B, N, C).

    value (B*V*heads, d, h, w); uv (B, V, N, A, 2) reference points in [0, 1]; either off (B, N, heads, A, P, 2)
    offsets in the same unit and att (B, N, heads, A*P) softmax weights, computed once per query (and q, lin None),
    or (off, att None) q (B, N, C) the queries and the linear maps of their offsets (W_off (heads*A*P*2, C), b_off;
    offsets in feature-map pixels, as Deformable DETR) and of their attention logits (W_att (heads*A*P, C), b_att;
    softmax over the A*P samples of a head), computed again in every group (less memory, more time); order
    (B, V, N) the queries of each view, the `lens` (B, V) hit ones first. The (batch, view) rows are sampled in
    groups of at most `chunk` query-view pairs (each row padded to the longest of its group, not of the batch) and
    summed in place; nothing of a group is kept for the backward pass, which computes each group's offsets,
    weights and samples again and adds its gradients in place (the value's into the group's slice, the queries'
    and the four maps' by index). So the layer's training memory is its inputs, their gradients and one group, the
    cost one more `grid_sample` and three small products per group (docs/notebook/RESULTS.md, CVA memory). The
    backward pass is checked against plain autograd and by gradcheck in tests/test_cva.py.
    """

    @staticmethod
    @torch.amp.custom_fwd(device_type="cuda", cast_inputs=torch.float32)
    def forward(ctx, value, uv, off, att, q, w_off, b_off, w_att, b_att, order, lens, shape, chunk):
        b, v, n = order.shape
        hd = shape[0]
        c = value.shape[1] * hd
        lin = (w_off, b_off, w_att, b_att)
        norm = value.new_tensor([value.shape[-1], value.shape[-2]])                # offsets in map pixels: / (w, h)
        slots = value.new_zeros(b * n, c)
        groups = _groups(lens.view(-1).tolist(), chunk)
        for g in groups:
            grid, w, q_idx, _, valid, _, _ = _rows(uv, off, att, q, lin, order, lens, g, shape, norm)
            val = value[g[0] * hd:g[1] * hd]
            smp = F.grid_sample(val, grid, mode="bilinear", padding_mode="zeros", align_corners=False)  # (rows*h, d, L, AP)
            # a multiply and a sum over the points: einsum would run this as rows*heads*L products of (d, P) x (P, 1)
            out = (smp * w).sum(-1)                                                  # (rows*heads, d, L)
            del smp
            out = out.view(g[1] - g[0], hd, -1, g[2]).permute(0, 3, 1, 2) * valid[..., None, None]   # (rows, L, heads, d)
            slots.index_add_(0, q_idx, out.reshape(-1, c))
        ctx.save_for_backward(value, uv, off, att, q, w_off, b_off, w_att, b_att, order, lens)
        ctx.shape, ctx.groups = shape, groups
        return slots.view(b, n, c)

    @staticmethod
    @torch.amp.custom_bwd(device_type="cuda")
    def backward(ctx, grad_slots):
        value, uv, off, att_q, q, w_off, b_off, w_att, b_att, order, lens = ctx.saved_tensors
        lin = (w_off, b_off, w_att, b_att)
        need_value, need_uv, need_off, need_att_q, need_q = ctx.needs_input_grad[:5]
        need_lin = any(ctx.needs_input_grad[5:9])
        need_att = need_att_q or need_q or need_lin    # the weights' gradient: queries and maps are reached through it
        need_grid = need_uv or need_off or need_q or need_lin
        hd, anchors, points = ctx.shape
        b, v, n = order.shape
        d = value.shape[1]
        c = d * hd
        fh, fw = value.shape[-2:]
        grad_slots = grad_slots.reshape(b * n, c)
        g_value = torch.zeros_like(value) if need_value else None
        g_uv = torch.zeros_like(uv) if need_uv else None
        g_off = torch.zeros_like(off) if need_off else None
        g_att = torch.zeros_like(att_q) if need_att_q else None
        g_q = torch.zeros_like(q).view(b * n, -1) if need_q else None
        g_lin = [torch.zeros_like(t) for t in lin] if need_lin else None
        norm = value.new_tensor([fw, fh])
        for g in ctx.groups:
            rows, L = g[1] - g[0], g[2]
            grid, w, q_idx, p_idx, valid, q_rows, att = _rows(uv, off, att_q, q, lin, order, lens, g, ctx.shape, norm)
            val = value[g[0] * hd:g[1] * hd]
            go = grad_slots.index_select(0, q_idx).view(rows, L, hd, d) * valid[..., None, None]
            go = go.permute(0, 2, 3, 1).reshape(rows * hd, d, L, 1)
            g_logit = None
            if need_att:
                smp = F.grid_sample(val, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
                g_w = (smp * go).sum(1).view(rows, hd, L, -1).permute(0, 2, 1, 3)     # (rows, L, heads, AP)
                del smp
                if need_att_q:
                    g_att.view(b * n, -1).index_add_(0, q_idx, g_w.reshape(rows * L, -1))
                if need_q or need_lin:
                    g_logit = att * (g_w - (g_w * att).sum(-1, keepdim=True))         # through the softmax
                    g_logit = g_logit.reshape(rows * L, -1)
            g_smp = (go * w).contiguous()                                            # (rows*heads, d, L, AP)
            gv, gg = torch.ops.aten.grid_sampler_2d_backward(g_smp, val, grid, 0, 0, False, [need_value, need_grid])
            del g_smp
            if need_value:
                g_value[g[0] * hd:g[1] * hd] += gv
            del gv
            if need_grid:
                g_loc = (2 * gg).view(rows, hd, L, anchors, points, 2).permute(0, 2, 1, 3, 4, 5)   # (rows, L, heads, A, P, 2)
                if need_uv:
                    g_uv.view(b * v * n, -1).index_add_(0, p_idx, g_loc.sum((2, 4)).reshape(rows * L, -1))
                if need_off:
                    g_off.view(b * n, -1).index_add_(0, q_idx, g_loc.reshape(rows * L, -1))
                if need_q or need_lin:
                    g_raw = (g_loc / norm).reshape(rows * L, -1)                     # through offsets = raw / norm
                    if need_q:
                        g_q.index_add_(0, q_idx, g_raw @ w_off + g_logit @ w_att)
                    if need_lin:
                        g_lin[0].addmm_(g_raw.t(), q_rows)
                        g_lin[1] += g_raw.sum(0)
                        g_lin[2].addmm_(g_logit.t(), q_rows)
                        g_lin[3] += g_logit.sum(0)
        g_q = g_q.view_as(q) if need_q else None
        return (g_value, g_uv, g_off, g_att, g_q, *(g_lin if need_lin else [None] * 4), None, None, None, None)
