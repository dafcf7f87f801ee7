"""Episodic memory (§3.3): a topological graph of the observed viewpoints, the global action
probabilities over it (Eq. 8) and the fusion with the local ones (Eq. 9), for a batch of episodes.

Node embeddings (Eq. 7): the pillar features F~3d over Omega_n and all heights, average-pooled; a node
seen again averages its embeddings. The memory of B episodes is one padded tensor: node slot k of
episode b is the env's observed node k (ver_sim.vector_env), so the graph's edges and visited flags
live in the env and the memory holds the running means.
Global action (Eq. 8): MLT over [E; G], MLP, softmax over the legal nodes.
Fusion (Eq. 9), three forms (`fusion`):
- "paper": p_hat = W_g p_g + (1 - W_g) [p_backtrack; p2d], every node that is not a current candidate
  taking the local STOP probability as its backtracking mass, visited nodes legal, then normalised.
  Copying p_stop onto every other node caps the fused STOP near 1 / (number of nodes) (issue 10).
- "masked" (default; DUET's graph action space): visited nodes other than the current one (STOP) are
  not legal; the local mass of visited candidates (going back) is the backtracking mass, shared by
  the unvisited nodes that are not candidates; both p_g and the local distribution sum to one over
  the legal nodes, so p_hat does too and a confident STOP can reach 1.
- "revisit" (not in the paper nor DUET): every observed node is legal, visited ones too, so the agent can
  walk back (an R4R reference goes back over viewpoints it passed on 85% of its training instructions, and
  ends at one on 15%); the local distribution stays on the current node (STOP) and the candidates, the
  nodes that are no candidates take no local mass (nothing of p_stop is copied), and p_hat sums to one
  over the legal nodes as in "masked".
"""
from __future__ import annotations

import math

import torch
from torch import nn

from .state import MLT, cell_centres, neighbourhood

FUSIONS = ("masked", "paper", "revisit")
PILLAR_POOLS = ("mean", "max")


def pillar_embeddings(vol: torch.Tensor, cells: torch.Tensor, omega: int = 9, pool: str = "mean") -> torch.Tensor:
    """Eq. (7): vol F~3d (B, C, Z, Y, X), cells (B, N, 2) (iy, ix) -> (B, N, C): the mean over
    Omega_n x all heights (cells of Omega outside the volume are left out). pool="max": the maximum
    over the same cells instead (a departure: a chair in one of the 36 cells of a 3 x 3 x 4 pillar is
    1/36 of its mean)."""
    if pool not in PILLAR_POOLS:
        raise ValueError(f"pool must be one of {PILLAR_POOLS}, got {pool!r}")
    b, c, z, ny, nx = vol.shape
    col = (vol.mean(2) if pool == "mean" else vol.amax(2)).flatten(2)        # (B, C, Y*X): over z
    feats = vol.new_zeros(b, c, cells.shape[1]) if pool == "mean" else vol.new_full((b, c, cells.shape[1]), float("-inf"))
    count = vol.new_zeros(b, 1, cells.shape[1])
    for dy, dx in neighbourhood(omega):
        iy, ix = cells[..., 0] + dy, cells[..., 1] + dx
        inside = ((iy >= 0) & (iy < ny) & (ix >= 0) & (ix < nx)).to(vol.dtype)[:, None]
        idx = (iy.clamp(0, ny - 1) * nx + ix.clamp(0, nx - 1))[:, None].expand(-1, c, -1)
        got = torch.gather(col, 2, idx)
        if pool == "mean":
            feats = feats + got * inside
        else:
            feats = torch.maximum(feats, got.masked_fill(inside == 0, float("-inf")))
        count = count + inside
    if pool == "max":                  # a pillar wholly outside the volume: zeros, as the mean gives
        return torch.where(count > 0, feats, torch.zeros_like(feats)).transpose(1, 2)
    return (feats / count.clamp(min=1)).transpose(1, 2)


def view_embeddings(vol: torch.Tensor, rel: torch.Tensor, lo, hi, half_angle: float) -> torch.Tensor:
    """What lies beyond each candidate, seen from the current viewpoint (a departure from Eq. 7, the
    counterpart of DUET's candidate view features): vol F~3d (B, C, Z, Y, X), rel (B, N, >=2) the
    candidates' volume-frame offsets from the viewpoint (the volume's centre) -> (B, N, C), the mean over
    all heights of the cells whose bearing is within half_angle degrees of the candidate's and which lie
    no nearer than it. An entry at the viewpoint itself (rel = 0), or whose cone holds no cell, gets zeros.
    A pillar (Eq. 7) covers the 3 x 3 cells around a node; two edges of one sector differ in what lies
    past them (the rooms entered, the objects passed), which only this reaches."""
    ny, nx = vol.shape[-2:]
    gy, gx = torch.meshgrid(*cell_centres((ny, nx), lo, hi, vol.device), indexing="ij")
    cell = torch.stack([gx, gy], -1).reshape(1, 1, ny * nx, 2)                     # (1, 1, Y*X, 2)
    r = rel[..., None, :2].float()                                                 # (B, N, 1, 2)
    d_c, d_r = cell.norm(dim=-1), r.norm(dim=-1)                                   # (1, 1, YX), (B, N, 1)
    cos = (cell * r).sum(-1) / (d_c * d_r).clamp(min=1e-6)
    w = (cos >= math.cos(math.radians(half_angle))) & (d_c >= d_r) & (d_r > 1e-3)
    w = w.to(vol.dtype)                                                            # (B, N, Y*X)
    col = vol.mean(2).flatten(2)                                                   # (B, C, Y*X): over z
    return torch.einsum("bcn,bkn->bkc", col, w) / w.sum(-1, keepdim=True).clamp(min=1)


class BatchMemory:
    """The node embeddings of B episodes as running means: sums (B, V, C) and counts (B, V). Updates
    are out of place, so gradients flow back through the memory to the steps that wrote it."""

    def __init__(self, batch: int, dim: int, device=None, dtype=torch.float32):
        self.sum = torch.zeros(batch, 0, dim, device=device, dtype=dtype)
        self.count = torch.zeros(batch, 0, device=device, dtype=dtype)
        self.last_visit = torch.zeros(batch, 0, dtype=torch.long, device=device)   # 1-based step, 0 = never
        self.steps = torch.zeros(batch, dtype=torch.long, device=device)          # decisions made so far

    def _grow(self, v: int) -> None:
        have = self.sum.shape[1]
        if v > have:
            self.sum = nn.functional.pad(self.sum, (0, 0, 0, v - have))
            self.count = nn.functional.pad(self.count, (0, v - have))
            self.last_visit = nn.functional.pad(self.last_visit, (0, v - have))

    def update(self, slots: torch.Tensor, valid: torch.Tensor, emb: torch.Tensor, n_nodes: int) -> None:
        """slots (B, N) node slots of [current] + candidates (anything where invalid), valid (B, N) bool
        (False for padding and for episodes that have ended), emb (B, N, C)."""
        self._grow(n_nodes)
        w = valid.to(emb.dtype)
        idx = slots.clamp(min=0)
        add = torch.zeros_like(self.sum).scatter_add(1, idx[..., None].expand_as(emb), emb * w[..., None])
        cnt = torch.zeros_like(self.count).scatter_add(1, idx, w)
        self.sum = self.sum + add.to(self.sum.dtype)
        self.count = self.count + cnt

    def visit(self, current: torch.Tensor, active: torch.Tensor, n_nodes: int) -> None:
        """The active episodes (B,) bool make a decision at node slot current (B,): it is marked as
        visited at this step (1-based)."""
        self._grow(n_nodes)
        self.steps = self.steps + active.long()
        rows = torch.arange(len(current), device=current.device)
        cur = self.last_visit[rows, current]
        self.last_visit = self.last_visit.index_put((rows, current), torch.where(active, self.steps, cur))

    def visit_steps(self, n_nodes: int) -> torch.Tensor:
        """(B, n_nodes) long: the step of each node's last visit, 0 for a node never visited."""
        self._grow(n_nodes)
        return self.last_visit[:, :n_nodes]

    def embeddings(self, n_nodes: int) -> torch.Tensor:
        """(B, n_nodes, C): the mean of every embedding a node received (zeros for one never seen)."""
        self._grow(n_nodes)
        return self.sum[:, :n_nodes] / self.count[:, :n_nodes, None].clamp(min=1)

    def reset_rows(self, rows: torch.Tensor) -> None:
        """Forget the episodes in `rows` (B,) bool (a slot that starts a new episode)."""
        keep = (~rows).to(self.sum.dtype)
        self.sum = self.sum * keep[:, None, None]
        self.count = self.count * keep[:, None]
        self.last_visit = self.last_visit * keep.long()[:, None]
        self.steps = self.steps * keep.long()


def slot_mask(n_nodes: int, slots: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(B, n_nodes) bool: True at the node slots (B, N) whose entry is valid. Padding writes into a spare
    column (a scatter with repeated indices would let a padded False overwrite a real True)."""
    idx = torch.where(valid, slots, torch.full_like(slots, n_nodes))
    out = torch.zeros(slots.shape[0], n_nodes + 1, dtype=torch.bool, device=slots.device)
    return out.scatter(1, idx, True)[:, :n_nodes]


def legal_nodes(node_mask: torch.Tensor, visited: torch.Tensor, current: torch.Tensor, fusion: str = "masked"):
    """(B, V) bool: the nodes an action may name. "masked": the unvisited nodes and the current one
    (STOP); "paper" and "revisit": every observed node."""
    if fusion in ("paper", "revisit"):
        return node_mask
    if fusion != "masked":
        raise ValueError(f"fusion must be one of {FUSIONS}, got {fusion!r}")
    is_cur = torch.zeros_like(node_mask)
    is_cur[torch.arange(len(current), device=current.device), current] = True
    return node_mask & (~visited | is_cur)


class GlobalActionHead(nn.Module):
    """Eq. (8) and (9). text (B, L, C), text_mask (B, L), nodes (B, V, C), legal (B, V) bool."""

    def __init__(self, dim: int, layers: int = 4, heads: int = 8, ffn: int | None = None, dropout: float = 0.1,
                 graph_attention: bool = False):
        super().__init__()
        self.mlt = MLT(dim, layers, heads, ffn or 2 * dim, dropout)
        self.mlp = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, 1))
        self.w_g = nn.Parameter(torch.zeros(()))                  # W_g = sigmoid(w_g): learnable, starts at 0.5
        if graph_attention:        # DUET's graph-aware self-attention: a linear map of the walk between two nodes
            self.pair_bias = nn.Linear(1, 1)
            nn.init.zeros_(self.pair_bias.weight)
            nn.init.zeros_(self.pair_bias.bias)

    def bias(self, pair_dist: torch.Tensor | None) -> torch.Tensor | None:
        """The attention bias (B, V, V) of node pairs from their walk in m (B, V, V); None without the option."""
        if pair_dist is None or not hasattr(self, "pair_bias"):
            return None
        return self.pair_bias(pair_dist[..., None])[..., 0]

    def global_probs(self, text, text_mask, nodes, node_mask, legal=None, pair_dist=None):
        """Eq. (8): p_g (B, V), zero outside `legal` (default: every real node). The MLT attends to every
        real node (node_mask), visited ones included; pair_dist (B, V, V), the walk between two nodes,
        biases it where the head has graph attention."""
        legal = node_mask if legal is None else legal
        logits = self.mlp(self.mlt(text, text_mask, nodes, node_mask, token_bias=self.bias(pair_dist)))[..., 0].float()
        return logits.masked_fill(~legal, float("-inf")).softmax(-1)

    def fuse(self, p_g: torch.Tensor, p2d: torch.Tensor, slots: torch.Tensor, valid: torch.Tensor,
             node_mask: torch.Tensor, visited: torch.Tensor, current: torch.Tensor, fusion: str = "masked"):
        """Eq. (9). p_g (B, V); p2d (B, N+1) local probabilities of [STOP] + candidates; slots (B, N+1)
        their node slots (slots[:, 0] = current), valid (B, N+1); node_mask, visited (B, V) bool;
        current (B,). -> (p_hat (B, V) summing to one over the legal nodes, legal (B, V) bool)."""
        b, v = node_mask.shape
        legal = legal_nodes(node_mask, visited, current, fusion)
        is_cur = torch.zeros_like(node_mask)
        is_cur[torch.arange(b, device=p2d.device), current] = True
        idx = slots.clamp(min=0)
        is_cand = slot_mask(v, slots, valid) & node_mask
        p2d = p2d.float() * valid
        w = torch.sigmoid(self.w_g).float()
        if fusion == "paper":
            local = torch.zeros(b, v, device=p2d.device).scatter_add(1, idx, p2d)
            local = torch.where(is_cand, local, p2d[:, :1].expand(-1, v)) * legal
        elif fusion == "revisit":                                      # the local mass where it points
            local = torch.zeros(b, v, device=p2d.device).scatter_add(1, idx, p2d) * legal
            local = local / local.sum(1, keepdim=True).clamp(min=1e-12)
        else:
            cand_visited = torch.gather(visited & ~is_cur, 1, idx) & valid
            back = (p2d * cand_visited).sum(1, keepdim=True)          # local mass of going back
            local = torch.zeros(b, v, device=p2d.device).scatter_add(1, idx, p2d * ~cand_visited)
            far = legal & ~is_cand                                     # legal nodes that are not candidates
            n_far = far.sum(1, keepdim=True)
            local = torch.where(far, back / n_far.clamp(min=1), local) * legal
            local = local / local.sum(1, keepdim=True).clamp(min=1e-12)
        p_hat = (w * p_g + (1 - w) * local) * legal
        return p_hat / p_hat.sum(1, keepdim=True).clamp(min=1e-12), legal
