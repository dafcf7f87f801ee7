"""Volume state estimation (§3.2) and the local action probabilities it gives (§3.3, Eq. 6).

Eq. (3)/(5): the VER F3d (B, C, Z, Y, X) is split into Z height-aware groups of X*Y tokens; one
multi-layer transformer (MLT) with weights shared by the groups runs over [E; F_g] for each group.
Eq. (4): p3d = softmax over all X*Y*Z cells of MLP(F~3d).
Eq. (6): p_h = mean of p3d over z; the local action probability of candidate n is the sum of p_h
over its neighbourhood Omega_n in the XY plane (n = 0: the current viewpoint, i.e. STOP),
normalised over the candidates.
Supervision (§3.5): a Gaussian heatmap (sigma = 3 cells) around the teacher's next viewpoint, with
CenterNet's focal loss (alpha 2, beta 4).
"""
from __future__ import annotations

import math

import torch
from torch import nn

from .layers import EncoderLayer


class MLT(nn.Module):
    """Multi-layer transformer over the concatenation [E; F]: (B, L, C), (B, N, C) -> (B, N, C)."""

    def __init__(self, dim: int, layers: int, heads: int, ffn: int, dropout: float = 0.1):
        super().__init__()
        layer = EncoderLayer(dim, heads, ffn, dropout, batch_first=True, norm_first=True)
        layer.self_attn.dropout = 0.0    # dropout on the residual paths only: attention-probability dropout
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)   # takes SDPA's slow math path (bench_nav)
        self.token_type = nn.Embedding(2, dim)           # text vs. volume tokens

    def forward(self, text, text_mask, tokens, token_mask=None, return_text: bool = False, token_bias=None):
        """token_mask (B, N) bool, True = a real token (default: all). token_bias (B, N, N): added to the
        attention logits between tokens, every head, every layer (DUET's graph-aware self-attention)."""
        b, n, _ = tokens.shape
        l = text.shape[1]
        x = torch.cat([text + self.token_type.weight[0], tokens + self.token_type.weight[1]], 1)
        tok_pad = torch.zeros(b, n, dtype=torch.bool, device=tokens.device) if token_mask is None else ~token_mask
        pad = torch.cat([~text_mask, tok_pad], 1)
        if token_bias is None and return_text:
            y = self.encoder(x, src_key_padding_mask=pad)
            return y[:, l:], y[:, :l]
        if token_bias is None:
            mask = ~pad[:, None, None, :]                                       # (B, 1, 1, S), True = attend
        else:                  # an additive (B, 1, S, S) mask: DUET's graph-aware bias between the tokens
            mask = x.new_zeros(b, 1, l + n, l + n)
            mask[:, 0, l:, l:] = token_bias.to(x.dtype)
            mask = mask.masked_fill(pad[:, None, None, :], float("-inf"))
        layers = self.encoder.layers                                            # norm_first, as built above
        y = x
        for layer in layers if return_text else layers[:-1]:
            y = y + layer._sa_block(layer.norm1(y), mask, None)
            y = y + layer._ff_block(layer.norm2(y))
        if return_text:
            return y[:, l:], y[:, :l]
        return layers[-1].forward_rows(y, l, mask)    # the text rows of the last layer: read by nobody, not computed


class VolumeStateEstimator(nn.Module):
    """text (B, L, C), text_mask (B, L) bool (True = a word), F3d (B, C, Z, Y, X)
    -> logits (B, Z, Y, X) (p3d = softmax over all cells), F~3d (B, C, Z, Y, X).

    `extra` (B, Z, K, C): tokens that join each height group (REVERIE's object tokens, supplementary
    "Object Grounding"), `extra_mask` (B, K) bool their padding (True = real); their outputs (B, Z, K, C)
    come back third."""

    def __init__(self, dim: int, layers: int = 4, heads: int = 8, ffn: int | None = None, dropout: float = 0.1,
                 height_groups: bool = True, volume_shape: tuple[int, int, int] = (4, 15, 15)):
        super().__init__()
        self.height_groups = height_groups
        self.mlt = MLT(dim, layers, heads, ffn or 2 * dim, dropout)
        z, y, x = volume_shape
        self.pos = nn.Parameter(torch.zeros(1, dim, z, y, x))
        nn.init.trunc_normal_(self.pos, std=0.02)
        self.ego_pos = nn.Sequential(nn.Linear(3, dim), nn.ReLU(inplace=True), nn.Linear(dim, dim))
        self.mlp = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, 1))

    def forward(self, text, text_mask, vol, extra=None, heading=None, lo=(-6.0, -6.0, -1.5), hi=(6.0, 6.0, 2.0),
                extra_mask=None):
        """heading (B,) radians (simulator convention): each cell also gets an embedding of its position
        in the agent's egocentric frame (forward, right, up), so that words such as "left" can be grounded
        in the world-aligned volume (the paper's volume is egocentric, §3.1)."""
        b, c, z, y, x = vol.shape
        vol = vol + self.pos
        if heading is not None:
            vol = vol + self.ego_pos(egocentric_cells((z, y, x), lo, hi, heading)).permute(0, 4, 1, 2, 3)
        k = 0 if extra is None else extra.shape[2]
        ones = torch.ones(b, y * x, dtype=torch.bool, device=vol.device)
        if self.height_groups:          # Eq. (5): Z groups of X*Y tokens, shared weights
            g = vol.permute(0, 2, 3, 4, 1).reshape(b * z, y * x, c)
            gm = None
            if k:
                g = torch.cat([g, extra.reshape(b * z, k, c)], 1)
                if extra_mask is not None:
                    gm = torch.cat([ones, extra_mask], 1).repeat_interleave(z, 0)
            t = text.repeat_interleave(z, 0)
            m = text_mask.repeat_interleave(z, 0)
            res = self.mlt(t, m, g, gm)
            out, ext = res[:, : y * x].reshape(b, z, y, x, c), res[:, y * x:].reshape(b, z, k, c)
        else:                           # Eq. (3): one MLT over all X*Y*Z tokens
            g = vol.flatten(2).transpose(1, 2)
            gm = None
            if k:
                g = torch.cat([g, extra.reshape(b, z * k, c)], 1)
                if extra_mask is not None:
                    gm = torch.cat([ones.repeat(1, z), extra_mask.repeat(1, z)], 1)
            res = self.mlt(text, text_mask, g, gm)
            out, ext = res[:, : z * y * x].reshape(b, z, y, x, c), res[:, z * y * x:].reshape(b, z, k, c)
        logits = self.mlp(out)[..., 0]                                    # Eq. (4), before the softmax
        if extra is None:
            return logits, out.permute(0, 4, 1, 2, 3)
        return logits, out.permute(0, 4, 1, 2, 3), ext


def egocentric(offsets: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
    """World-axis offsets (..., 3) -> (forward, right, up) for a simulator heading (0 faces +y, positive
    turns right); heading broadcasts against offsets' leading dimensions."""
    sh, ch = torch.sin(heading), torch.cos(heading)
    fwd = offsets[..., 0] * sh + offsets[..., 1] * ch
    right = offsets[..., 0] * ch - offsets[..., 1] * sh
    return torch.stack([fwd, right, offsets[..., 2].expand_as(fwd)], -1)


def egocentric_cells(shape, lo, hi, heading: torch.Tensor) -> torch.Tensor:
    """Cell centres of a (Z, Y, X) volume in the egocentric frame, scaled by the volume's half-size:
    (B, Z, Y, X, 3)."""
    z, y, x = shape
    dev = heading.device
    axes = [lo[i] + (torch.arange(n, dtype=torch.float32, device=dev) + 0.5) * (hi[i] - lo[i]) / n
            for i, n in enumerate((x, y, z))]
    gz, gy, gx = torch.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    xyz = torch.stack([gx, gy, gz], -1)[None]                                    # (1, Z, Y, X, 3)
    ego = egocentric(xyz, heading.float()[:, None, None, None])
    return ego / torch.tensor([hi[0], hi[1], max(abs(lo[2]), hi[2])], device=dev)


def p3d(logits: torch.Tensor) -> torch.Tensor:
    """Eq. (4): softmax over all X*Y*Z cells. (B, Z, Y, X) -> (B, Z, Y, X)."""
    b = logits.shape[0]
    return logits.reshape(b, -1).softmax(-1).view_as(logits)


def neighbourhood(size: int) -> list[tuple[int, int]]:
    """Omega offsets (dy, dx) of |Omega| = size cells: 4 = 2x2, 9 = 3x3, 16 = 4x4, 25 = 5x5 around a cell."""
    k = int(round(math.sqrt(size)))
    if k * k != size:
        raise ValueError(f"|Omega| must be a square (4, 9, 16, 25), got {size}")
    lo = -(k // 2) if k % 2 else -(k // 2 - 1)
    return [(dy, dx) for dy in range(lo, lo + k) for dx in range(lo, lo + k)]


def cell_centres(shape_yx, lo, hi, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """The volume-frame y and x of the cell centres of a (Y, X) grid over [lo, hi]: (Y,), (X,) float32."""
    ny, nx = shape_yx
    cy = lo[1] + (torch.arange(ny, dtype=torch.float32, device=device) + 0.5) * (hi[1] - lo[1]) / ny
    cx = lo[0] + (torch.arange(nx, dtype=torch.float32, device=device) + 0.5) * (hi[0] - lo[0]) / nx
    return cy, cx


def candidate_cells(positions: torch.Tensor, lo, hi, shape_yx) -> torch.Tensor:
    """Volume-frame xy positions (B, N, >=2) -> cell indices (B, N, 2) as (iy, ix), clamped to the grid."""
    ny, nx = shape_yx
    fx = (positions[..., 0] - lo[0]) / (hi[0] - lo[0]) * nx
    fy = (positions[..., 1] - lo[1]) / (hi[1] - lo[1]) * ny
    return torch.stack([fy.floor().clamp(0, ny - 1), fx.floor().clamp(0, nx - 1)], -1).long()


def local_action_probs(p: torch.Tensor, cells: torch.Tensor, mask: torch.Tensor, omega: int = 9) -> torch.Tensor:
    """Eq. (6). p (B, Z, Y, X) = p3d; cells (B, N+1, 2) = (iy, ix) of the current viewpoint (index 0)
    and the N candidates; mask (B, N+1) bool. -> p2d (B, N+1), normalised over the valid entries."""
    ph = p.mean(1)                                                        # mean over the height
    b, ny, nx = ph.shape
    acc = torch.zeros(cells.shape[:2], dtype=p.dtype, device=p.device)
    for dy, dx in neighbourhood(omega):
        iy = (cells[..., 0] + dy).clamp(0, ny - 1)
        ix = (cells[..., 1] + dx).clamp(0, nx - 1)
        inside = ((cells[..., 0] + dy) >= 0) & ((cells[..., 0] + dy) < ny) & ((cells[..., 1] + dx) >= 0) & ((cells[..., 1] + dx) < nx)
        acc = acc + torch.gather(ph.reshape(b, -1), 1, iy * nx + ix) * inside
    acc = acc * mask
    return acc / acc.sum(-1, keepdim=True).clamp(min=1e-12)


def gaussian_heatmap(cell: torch.Tensor, shape: tuple[int, int, int], sigma: float = 3.0) -> torch.Tensor:
    """Target heatmap (B, Z, Y, X) with peak 1 at each (iy, ix) of cell (B, 2), the same in every z."""
    z, ny, nx = shape
    yy = torch.arange(ny, dtype=torch.float32, device=cell.device)[None, :, None]
    xx = torch.arange(nx, dtype=torch.float32, device=cell.device)[None, None, :]
    d2 = (yy - cell[:, 0, None, None].float()) ** 2 + (xx - cell[:, 1, None, None].float()) ** 2
    h = torch.exp(-d2 / (2 * sigma ** 2))
    return h[:, None].expand(-1, z, -1, -1)


def centernet_focal(pred: torch.Tensor, gt: torch.Tensor, alpha: float = 2.0, beta: float = 4.0,
                    per_sample: bool = False) -> torch.Tensor:
    """CenterNet `_neg_loss`: pred and gt (B, ...) in [0, 1]; gt == 1 at the peaks. The batch's sum over
    its peaks (CenterNet), or with `per_sample` each sample normalised by its own peaks: (B,)."""
    pred = pred.float().clamp(1e-4, 1 - 1e-4)
    pos = gt.eq(1).float()
    neg = 1 - pos
    dims = tuple(range(1, pred.dim())) if per_sample else tuple(range(pred.dim()))
    pos_loss = (torch.log(pred) * (1 - pred) ** alpha * pos).sum(dims)
    neg_loss = (torch.log(1 - pred) * pred ** alpha * (1 - gt) ** beta * neg).sum(dims)
    n = pos.sum(dims)
    return -(pos_loss + neg_loss) / n.clamp(min=1)
