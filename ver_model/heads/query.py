"""Query heads for boxes (DETR / BEVFormer style): learned queries, a transformer decoder over the
volume tokens, a box regressor and (for detection) a class classifier.

Box parameters: centre = lo + sigmoid * (hi - lo) in the volume frame; size = exp (metres);
yaw = atan2(sin, cos). Boxes come out as [cx, cy, cz, dx, dy, dz, yaw] (DESIGN.md).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class MemoryDecoderLayer(nn.TransformerDecoderLayer):
    """nn.TransformerDecoderLayer whose cross-attention never projects the memory.

    Per head h, the logit of query q against memory token m_j is q_h . (Wk_h m_j + bk_h) = (Wk_h^T q_h) . m_j
    plus a term that does not depend on j (the softmax cancels it), and the output sum_j p_j (Wv_h m_j + bv_h)
    is Wv_h (sum_j p_j m_j) + bv_h. So the queries are moved into the
    memory's space instead of the N memory tokens into the key and value spaces: the same function, the same
    parameters (state dicts load either way), but work and memory in heads x queries x N instead of
    2 x dim x N plus the packed key/value copies (the cost of the detection and layout heads over the 57,600
    cells of the 16x60x60 level; benchmarks/RESULTS.md). Masks are not supported (the heads use none).
    """

    def _mha_block(self, x, mem, attn_mask, key_padding_mask, is_causal=False):
        if attn_mask is not None or key_padding_mask is not None or not self.multihead_attn.batch_first:
            return super()._mha_block(x, mem, attn_mask, key_padding_mask, is_causal)
        a = self.multihead_attn
        e, h = a.embed_dim, a.num_heads
        d = e // h
        b, nq, _ = x.shape
        wq, wk, wv = a.in_proj_weight.split(e)
        bq, _, bv = a.in_proj_bias.split(e)
        q = F.linear(x, wq, bq).view(b, nq, h, d).transpose(1, 2) * d ** -0.5       # (B, heads, Q, d)
        qm = q @ wk.view(h, d, e)                                                    # (B, heads, Q, E): in memory space
        p = (qm.reshape(b, h * nq, e) @ mem.transpose(1, 2)).softmax(-1)              # (B, heads*Q, N)
        p = F.dropout(p, a.dropout, self.training)
        ctx = (p @ mem).view(b, h, nq, e)                                             # (B, heads, Q, E)
        out = ctx @ wv.view(h, d, e).transpose(1, 2) + bv.view(h, 1, d)               # (B, heads, Q, d)
        return self.dropout2(a.out_proj(out.transpose(1, 2).reshape(b, nq, e)))


class QueryHead(nn.Module):
    """memory (B, N, C), memory_pos (B, N, C) -> logits (B, Q, K) or None, boxes (B, Q, 7)."""

    def __init__(self, dim: int, n_queries: int, n_classes: int, layers: int, heads: int, ffn: int, lo, hi,
                 dropout: float = 0.0, prior_size: float = 0.5):
        super().__init__()
        self.queries = nn.Embedding(n_queries, dim)
        layer = MemoryDecoderLayer(dim, heads, ffn, dropout, batch_first=True)
        self.decoder = nn.TransformerDecoder(layer, layers)
        self.cls = nn.Linear(dim, n_classes) if n_classes else None
        self.box = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, 8))
        self.register_buffer("lo", torch.tensor(lo, dtype=torch.float32), persistent=False)
        self.register_buffer("hi", torch.tensor(hi, dtype=torch.float32), persistent=False)
        if self.cls is not None:
            nn.init.constant_(self.cls.bias, -4.6)            # prior probability 0.01 (focal loss)
        with torch.no_grad():
            self.box[-1].bias.zero_()
            self.box[-1].bias[3:6] = torch.log(torch.tensor(prior_size))
            self.box[-1].bias[7] = 1.0

    def forward(self, memory, memory_pos):
        b = memory.shape[0]
        q = self.queries.weight[None].expand(b, -1, -1)
        h = self.decoder(q, memory + memory_pos)
        raw = self.box(h)
        centre = self.lo + torch.sigmoid(raw[..., :3]) * (self.hi - self.lo)
        size = torch.exp(raw[..., 3:6].clamp(-5, 3))
        yaw = torch.atan2(raw[..., 6], raw[..., 7])
        boxes = torch.cat([centre, size, yaw[..., None]], -1)
        return (self.cls(h) if self.cls is not None else None), boxes
