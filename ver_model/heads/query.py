"""Query heads for boxes (DETR / BEVFormer style): learned queries, a transformer decoder over the
volume tokens, a box regressor and (for detection) a class classifier.

Box parameters: centre = lo + sigmoid * (hi - lo) in the volume frame; size = exp (metres);
yaw = atan2(sin, cos). Boxes come out as [cx, cy, cz, dx, dy, dz, yaw] (DESIGN.md).
"""
from __future__ import annotations

import torch
from torch import nn

from ..layers import MemoryDecoderLayer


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
