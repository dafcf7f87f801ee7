"""Query heads for boxes: learned queries, a transformer decoder over the volume, a box regressor and (for
detection) a class classifier.

Two decoders (`model.box_head`):
- `deformable` (the default; the released code's `VoxelDetectionTransformerDecoder`, BEVFormer's head,
  reference/perception.md §0): Deformable DETR's decoder in 3D. Each query has a reference point; its
  cross-attention samples the volume at learned offsets around it (trilinear `grid_sample`) instead of
  attending to every cell, and each decoder layer refines the box centre from the previous layer's
  (iterative box refinement: centre = sigmoid(inverse_sigmoid(ref) + delta)); every layer is supervised.
- `dense`: DETR's decoder, global cross-attention over every cell (our first head; it learned neither boxes
  nor layouts in two epochs: at init a query's softmax over the 57,600 cells of the 16x60x60 level is near
  uniform, so its output is the volume's mean and barely depends on the input; docs/notebook/RESULTS.md).

Where the deformable head's reference points start (`model.det_seeds`):
- `learned` (the paper and the released code): one learned reference point per query, the same for every
  viewpoint; a query finds its object only by the offsets its few samples around that fixed point suggest.
- `occupancy` (a departure; two-stage Deformable DETR's query selection with DINO's "mixed" queries): the
  reference points are the cells the occupancy head finds most likely an object at that viewpoint (the
  peaks of P(object class) smoothed over 3x3x3 cells), their position embedded by an MLP; the content
  half stays learned. The selection is not differentiated; the occupancy loss trains the scores.
- `heatmap` (a departure; CenterPoint's centre heatmap with TransFusion's query initialisation): a per-cell
  MLP predicts, per detection class, a heatmap of object centres, trained with CenterNet's focal loss on a
  Gaussian at each box centre. The reference points are its class-wise local maxima, best first over every
  (class, cell); each query adds an embedding of its peak's class to its content, and its score is the
  decoder's probability of that class times the peak's heat (TransFusion's rule at inference).

Box parameters: centre in the volume frame inside [lo, hi]; size = exp (metres); yaw = atan2(sin, cos).
Boxes come out as [cx, cy, cz, dx, dy, dz, yaw] (docs/design.md, "Boxes and layouts").
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ..cva import init_projections
from ..layers import MemoryDecoderLayer


def inverse_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    x = x.clamp(eps, 1 - eps)
    return torch.log(x / (1 - x))


def box_branch(dim: int, prior_size: float) -> nn.Sequential:
    """MLP -> 8 raw box parameters (3 centre, 3 log size, sin, cos), initialised to a box of `prior_size`
    metres at yaw 0."""
    mlp = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, 8))
    with torch.no_grad():
        mlp[-1].bias.zero_()
        mlp[-1].bias[3:6] = math.log(prior_size)
        mlp[-1].bias[7] = 1.0
    return mlp


def decode_box(raw: torch.Tensor, centre01: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """raw (..., 8), centre01 (..., 3) in [0, 1] of the volume -> boxes (..., 7) in metres."""
    size = torch.exp(raw[..., 3:6].clamp(-5, 3))
    yaw = torch.atan2(raw[..., 6], raw[..., 7])
    return torch.cat([lo + centre01 * (hi - lo), size, yaw[..., None]], -1)


class QueryHead(nn.Module):
    """The dense (DETR) head: memory (B, N, C), memory_pos (B, N, C) -> logits (B, Q, K) or None, boxes (B, Q, 7)."""

    def __init__(self, dim: int, n_queries: int, n_classes: int, layers: int, heads: int, ffn: int, lo, hi,
                 dropout: float = 0.0, prior_size: float = 0.5):
        super().__init__()
        self.queries = nn.Embedding(n_queries, dim)
        layer = MemoryDecoderLayer(dim, heads, ffn, dropout, batch_first=True)
        self.decoder = nn.TransformerDecoder(layer, layers)
        self.cls = nn.Linear(dim, n_classes) if n_classes else None
        self.box = box_branch(dim, prior_size)
        self.register_buffer("lo", torch.tensor(lo, dtype=torch.float32), persistent=False)
        self.register_buffer("hi", torch.tensor(hi, dtype=torch.float32), persistent=False)
        if self.cls is not None:
            nn.init.constant_(self.cls.bias, -4.6)            # prior probability 0.01 (focal loss)

    def forward(self, memory, memory_pos):
        b = memory.shape[0]
        q = self.queries.weight[None].expand(b, -1, -1)
        h = self.decoder(q, memory + memory_pos)
        raw = self.box(h)
        boxes = decode_box(raw, torch.sigmoid(raw[..., :3]), self.lo, self.hi)
        return (self.cls(h) if self.cls is not None else None), boxes


class VolumeDeformableAttention(nn.Module):
    """3D deformable attention of queries over a volume (the released code's `VoxelCustomMSDeformableAttention`,
    one level): query (B, Q, C), ref (B, Q, 3) in [0, 1] as (x, y, z), volume (B, C, Z, Y, X) -> (B, Q, C).

    Per head, `points` offsets around the reference point and softmax weights, both linear in the query;
    the volume is sampled trilinearly. Offsets are in cells of `unit` (Z, Y, X) (the coarsest level's grid),
    so a head shared by several levels samples the same metric neighbourhood at each."""

    def __init__(self, dim: int, heads: int, points: int, unit):
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} must be divisible by heads {heads}")
        self.heads, self.points = heads, points
        self.offsets = nn.Linear(dim, heads * points * 3)
        self.weights = nn.Linear(dim, heads * points)
        self.value = nn.Linear(dim, dim)
        self.out = nn.Linear(dim, dim)
        z, y, x = unit
        self.register_buffer("unit", torch.tensor([x, y, z], dtype=torch.float32), persistent=False)
        # Deformable DETR's initialisation: head h looks along its own direction, point i at distance i + 1
        nn.init.zeros_(self.offsets.weight)
        th = torch.arange(heads, dtype=torch.float32) * (2 * math.pi / heads)
        d = torch.stack([th.cos(), th.sin(), torch.zeros(heads)], -1)
        d = d / d.abs().max(-1, keepdim=True).values
        grid = d[:, None, :] * torch.arange(1, points + 1, dtype=torch.float32)[None, :, None]
        with torch.no_grad():
            self.offsets.bias.copy_(grid.flatten())
        init_projections(self.weights, self.value, self.out)

    def forward(self, query, ref, volume):
        b, q, c = query.shape
        h, p = self.heads, self.points
        nz, ny, nx = volume.shape[2:]
        v = self.value(volume.flatten(2).transpose(1, 2))                           # (B, N, C)
        v = v.transpose(1, 2).reshape(b * h, c // h, nz, ny, nx)
        off = self.offsets(query).view(b, q, h, p, 3) / self.unit
        loc = ref[:, :, None, None, :] + off                                         # (B, Q, heads, P, 3) in [0, 1]
        grid = (2 * loc - 1).permute(0, 2, 1, 3, 4).reshape(b * h, q, p, 1, 3)
        s = F.grid_sample(v, grid, mode="bilinear", padding_mode="zeros", align_corners=False)   # (B*h, d, Q, P, 1)
        w = self.weights(query).view(b, q, h, p).softmax(-1).permute(0, 2, 1, 3).reshape(b * h, 1, q, p, 1)
        o = (s * w).sum((3, 4)).view(b, h, c // h, q).permute(0, 3, 1, 2).reshape(b, q, c)
        return self.out(o)


class DeformableDecoderLayer(nn.Module):
    """Deformable DETR's decoder layer (post-norm): self-attention among the queries, deformable
    cross-attention into the volume, FFN."""

    def __init__(self, dim: int, heads: int, points: int, ffn: int, dropout: float, unit):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.norm1 = nn.LayerNorm(dim)
        self.cross = VolumeDeformableAttention(dim, heads, points, unit)
        self.norm2 = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(nn.Linear(dim, ffn), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(ffn, dim))
        self.norm3 = nn.LayerNorm(dim)
        self.drop = nn.Dropout(dropout)

    def forward(self, tgt, pos, ref, volume):
        qk = tgt + pos
        tgt = self.norm1(tgt + self.drop(self.self_attn(qk, qk, tgt, need_weights=False)[0]))
        tgt = self.norm2(tgt + self.drop(self.cross(tgt + pos, ref, volume)))
        return self.norm3(tgt + self.drop(self.ffn(tgt)))


def objectness_seeds(logits: torch.Tensor, n: int, classes, kernel: int = 3) -> torch.Tensor:
    """Occupancy logits (B, K, Z, Y, X) -> the n cells most likely inside an object, as reference points
    (B, n, 3) in [0, 1] of the volume, (x, y, z) at cell centres. A cell's score is P(one of `classes`)
    averaged over its kernel^3 neighbourhood, itself counted twice (so a blob's middle outranks its rim, a
    flat blob of labels still has one top, and a one-cell-thin object its own cells). The local maxima of
    the score over kernel^3 cells come first, best first (CenterNet's max-pool suppression), then the other
    cells; exact ties go to the lower index (1e-7 a cell: about one float32 step at scores near 1)."""
    b, _, nz, ny, nx = logits.shape
    if n > nz * ny * nx:
        raise ValueError(f"{n} seeds asked of a {nz}x{ny}x{nx} volume")
    p = logits.float().softmax(1)[:, list(classes)].sum(1, keepdim=True)       # (B, 1, Z, Y, X) P(object)
    score = F.avg_pool3d(p, kernel, 1, kernel // 2, count_include_pad=False) + p / kernel ** 3   # itself twice
    score = score - 1e-7 * torch.arange(score.numel() // b, device=score.device).view_as(score[0])   # ties
    peak = score == F.max_pool3d(score, kernel, 1, kernel // 2)
    score = torch.where(peak, score, score - 2.0).flatten(1)                 # every peak before any other cell
    idx = score.topk(n, 1).indices
    z, y, x = idx // (ny * nx), (idx // nx) % ny, idx % nx
    return torch.stack([(x + 0.5) / nx, (y + 0.5) / ny, (z + 0.5) / nz], -1)


class CentreHeatmapHead(nn.Module):
    """CenterPoint's heatmap branch: volume (B, C, Z, Y, X) -> logits (B, K, Z, Y, X) of "the centre of an object
    of class k is in this cell". A per-cell MLP like the occupancy head (the volume's cells already mix their
    neighbours in the encoder; CenterPoint's 3x3 conv, made 3x3x3 here, made a training step 1.4x as long on
    this CPU); the bias at prior 0.01 (RetinaNet's, so the negatives' share of CenterNet's loss starts small)."""

    def __init__(self, dim: int, n_classes: int):
        super().__init__()
        self.net = nn.Sequential(nn.Conv3d(dim, dim, 1), nn.ReLU(inplace=True), nn.Conv3d(dim, n_classes, 1))
        nn.init.constant_(self.net[-1].bias, -4.6)

    def forward(self, volume):
        return self.net(volume)


def centre_heatmap_targets(targets, n_classes: int, shape, lo: torch.Tensor, hi: torch.Tensor,
                           min_sigma: float = 0.5) -> torch.Tensor:
    """The heatmap labels (B, K, Z, Y, X) of CenterNet: for each box (class k, centre inside the volume) a
    Gaussian centred on the cell that holds its centre (value 1 there), sigma per axis (extent in cells + 1) / 6
    (CenterNet's diameter / 6, the extent that of the box's axis-aligned footprint), at least `min_sigma`
    cells; the maximum where boxes of one class overlap. targets: list of (classes (N,), boxes (N, 7))."""
    nz, ny, nx = shape
    n = torch.tensor([nx, ny, nz], device=lo.device, dtype=torch.float32)
    cell = (hi - lo) / n
    grid = torch.stack(torch.meshgrid(*(torch.arange(k, device=lo.device, dtype=torch.float32) for k in (nx, ny, nz)),
                                      indexing="ij"), -1)                 # (X, Y, Z, 3) as (x, y, z)
    out = torch.zeros(len(targets), n_classes, nx, ny, nz, device=lo.device)
    for b, (cls, boxes) in enumerate(targets):
        if not len(boxes):
            continue
        c01 = (boxes[:, :3] - lo) / (hi - lo)
        inside = ((c01 >= 0) & (c01 < 1)).all(-1)
        cls, boxes, c01 = cls[inside], boxes[inside], c01[inside]
        if not len(boxes):
            continue
        peak = (c01 * n).floor()                                             # (N, 3) the cell of the centre
        cs, sn = boxes[:, 6].cos().abs(), boxes[:, 6].sin().abs()
        ext = torch.stack([boxes[:, 3] * cs + boxes[:, 4] * sn, boxes[:, 3] * sn + boxes[:, 4] * cs, boxes[:, 5]], -1)
        sigma = ((ext / cell + 1) / 6).clamp(min=min_sigma)                 # (N, 3) in cells
        d2 = ((grid[None] - peak[:, None, None, None]) / sigma[:, None, None, None]) ** 2
        g = torch.exp(-0.5 * d2.sum(-1))                                      # (N, X, Y, Z)
        idx = cls.long()[:, None, None, None].expand_as(g)
        out[b] = out[b].scatter_reduce(0, idx, g, reduce="amax")
    return out.permute(0, 1, 4, 3, 2).contiguous()                           # (B, K, Z, Y, X)


def heatmap_seeds(logits: torch.Tensor, n: int, kernel: int = 3):
    """Centre heatmap logits (B, K, Z, Y, X) -> the n best class-wise local maxima over every (class, cell)
    (TransFusion's query initialisation; CenterNet's max-pool suppression within each class): reference points
    (B, n, 3) in [0, 1] (x, y, z) at cell centres, their classes (B, n) and heats (B, n). A cell may seed one
    query per class; the non-peaks come after every peak, should fewer than n peaks exist."""
    b, k, nz, ny, nx = logits.shape
    if n > k * nz * ny * nx:
        raise ValueError(f"{n} seeds asked of {k} heatmaps of {nz}x{ny}x{nx} cells")
    heat = torch.sigmoid(logits.float())
    peak = heat == F.max_pool3d(heat, kernel, 1, kernel // 2)
    idx = torch.where(peak, heat, heat - 2.0).flatten(1).topk(n, 1).indices
    cls, cell = idx // (nz * ny * nx), idx % (nz * ny * nx)
    z, y, x = cell // (ny * nx), (cell // nx) % ny, cell % nx
    refs = torch.stack([(x + 0.5) / nx, (y + 0.5) / ny, (z + 0.5) / nz], -1)
    return refs, cls, heat.flatten(1).gather(1, idx)


def transfusion_scores(logits: torch.Tensor, seed_classes: torch.Tensor, heat: torch.Tensor) -> torch.Tensor:
    """TransFusion's inference score as logits: P(class) of the decoder times the query's heat, for its seed's
    class only (the others at probability 0). logits (B, Q, K), seed_classes (B, Q), heat (B, Q) -> (B, Q, K)."""
    onehot = F.one_hot(seed_classes, logits.shape[-1]).to(torch.float32)
    return inverse_sigmoid(torch.sigmoid(logits.float()) * heat[..., None].float() * onehot)


class DeformableQueryHead(nn.Module):
    """The deformable head: volume (B, C, Z, Y, X) [, seeds (B, Q, 3) in [0, 1]] -> per decoder layer
    (logits (B, Q, K) or None, boxes (B, Q, 7)), first layer first (the last is the prediction; the others
    are supervised too). With `seeded` the reference points come from the caller (objectness_seeds) and
    their positions are embedded; otherwise every query's is learned."""

    def __init__(self, dim: int, n_queries: int, n_classes: int, layers: int, heads: int, points: int, ffn: int,
                 lo, hi, unit, dropout: float = 0.0, prior_size: float = 0.5, seeded: bool = False,
                 seed_classes: int = 0):
        super().__init__()
        self.seeded = seeded
        if seed_classes and not seeded:
            raise ValueError("seed_classes embeds the class of each seed: the head must be seeded")
        self.seed_cls = nn.Embedding(seed_classes, dim) if seed_classes else None     # TransFusion's category embedding
        if seeded:
            self.queries = nn.Embedding(n_queries, dim)                 # content; the position comes from the seed
            self.seed_pos = nn.Sequential(nn.Linear(3, dim), nn.ReLU(inplace=True), nn.Linear(dim, dim))
        else:
            self.queries = nn.Embedding(n_queries, 2 * dim)             # content and position halves
            self.ref = nn.Linear(dim, 3)                                # initial reference point from the position
        self.layers = nn.ModuleList(DeformableDecoderLayer(dim, heads, points, ffn, dropout, unit) for _ in range(layers))
        self.box = nn.ModuleList(box_branch(dim, prior_size) for _ in range(layers))
        self.cls = nn.ModuleList(nn.Linear(dim, n_classes) for _ in range(layers)) if n_classes else None
        if self.cls is not None:
            for c in self.cls:
                nn.init.constant_(c.bias, -4.6)                         # prior probability 0.01 (focal loss)
        self.register_buffer("lo", torch.tensor(lo, dtype=torch.float32), persistent=False)
        self.register_buffer("hi", torch.tensor(hi, dtype=torch.float32), persistent=False)

    def learned_refs(self) -> torch.Tensor:
        """(Q, 3) in [0, 1]: the unseeded head's reference points, the same at every viewpoint."""
        return torch.sigmoid(self.ref(self.queries.weight.chunk(2, -1)[0]))

    def forward(self, volume, seeds: torch.Tensor | None = None, seed_classes: torch.Tensor | None = None):
        b = volume.shape[0]
        if self.seeded != (seeds is not None):
            raise ValueError("a seeded head needs seeds (B, Q, 3); a learned one takes none")
        if (self.seed_cls is not None) != (seed_classes is not None):
            raise ValueError("a head built with seed_classes needs the class of every seed (B, Q), and only then")
        if self.seeded:
            ref = seeds.to(volume.dtype)
            tgt = self.queries.weight[None].expand(b, -1, -1)
            if self.seed_cls is not None:
                tgt = tgt + self.seed_cls(seed_classes)
            pos = self.seed_pos(ref)
        else:
            pos, tgt = self.queries.weight[None].expand(b, -1, -1).chunk(2, -1)
            ref = self.learned_refs()[None].expand(b, -1, -1)
        outs = []
        for i, layer in enumerate(self.layers):
            tgt = layer(tgt, pos, ref, volume)
            raw = self.box[i](tgt)
            centre = torch.sigmoid(inverse_sigmoid(ref) + raw[..., :3])
            outs.append((self.cls[i](tgt) if self.cls is not None else None, decode_box(raw, centre, self.lo, self.hi)))
            ref = centre.detach()                                       # Deformable DETR: no gradient through the chain
        return outs
