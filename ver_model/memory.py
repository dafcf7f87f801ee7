"""Episodic memory (§3.3): a topological graph of the observed viewpoints, the global action
probabilities over it (Eq. 8) and the fusion with the local ones (Eq. 9).

Node embeddings (Eq. 7): the pillar features F~3d over Omega_n and all heights, average-pooled; a node
seen again averages its embeddings. Global action (Eq. 8): MLT over [E; G], MLP, softmax over the
nodes. Fusion (Eq. 9): p_hat = W_g p_g + (1 - W_g) [p_backtrack; p2d], where the local STOP
probability is used as the backtracking mass of the nodes that are not current candidates.
"""
from __future__ import annotations

import torch
from torch import nn

from .state import MLT, neighbourhood


def pillar_embeddings(vol: torch.Tensor, cells: torch.Tensor, omega: int = 9) -> torch.Tensor:
    """Eq. (7): vol F~3d (C, Z, Y, X), cells (N, 2) (iy, ix) -> (N, C): the mean over Omega_n x all heights."""
    c, z, ny, nx = vol.shape
    feats, count = torch.zeros(cells.shape[0], c, dtype=vol.dtype, device=vol.device), torch.zeros(cells.shape[0], 1, device=vol.device)
    for dy, dx in neighbourhood(omega):
        iy, ix = cells[:, 0] + dy, cells[:, 1] + dx
        inside = (iy >= 0) & (iy < ny) & (ix >= 0) & (ix < nx)
        iyc, ixc = iy.clamp(0, ny - 1), ix.clamp(0, nx - 1)
        col = vol[:, :, iyc, ixc].mean(1).T                                   # (N, C): mean over z
        feats = feats + col * inside[:, None]
        count = count + inside[:, None]
    return feats / count.clamp(min=1)


class EpisodicMemory:
    """The graph of one episode: node ids, embeddings (running means), visited flags, edges."""

    def __init__(self):
        self.ids: list[str] = []
        self.index: dict[str, int] = {}
        self.emb: list[torch.Tensor] = []
        self.count: list[int] = []
        self.visited: set[str] = set()
        self.edges: set[tuple[str, str]] = set()

    def update(self, current: str, neighbours: list[str], embeddings: torch.Tensor) -> None:
        """embeddings (1 + len(neighbours), C) of [current] + neighbours from this step's VER."""
        self.visited.add(current)
        for vid, e in zip([current] + list(neighbours), embeddings):
            if vid not in self.index:
                self.index[vid] = len(self.ids)
                self.ids.append(vid)
                self.emb.append(e)
                self.count.append(1)
            else:                                       # seen again: average the embeddings
                k = self.index[vid]
                self.emb[k] = (self.emb[k] * self.count[k] + e) / (self.count[k] + 1)
                self.count[k] += 1
        for nb in neighbours:
            self.edges.add(tuple(sorted((current, nb))))

    def embeddings(self) -> torch.Tensor:
        return torch.stack(self.emb)


class GlobalActionHead(nn.Module):
    """Eq. (8) and (9). text (B, L, C), text_mask (B, L), nodes (B, V, C), node_mask (B, V)
    -> p_g (B, V) and the fused p_hat (B, V) given the local probabilities mapped onto the nodes."""

    def __init__(self, dim: int, layers: int = 4, heads: int = 8, ffn: int | None = None, dropout: float = 0.1):
        super().__init__()
        self.mlt = MLT(dim, layers, heads, ffn or 2 * dim, dropout)
        self.mlp = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, 1))
        self.w_g = nn.Parameter(torch.zeros(()))                  # W_g = sigmoid(w_g): learnable, starts at 0.5

    def global_probs(self, text, text_mask, nodes, node_mask):
        logits = self.mlp(self.mlt(text, text_mask, nodes))[..., 0]
        return logits.masked_fill(~node_mask, float("-inf")).softmax(-1)

    def fuse(self, p_g: torch.Tensor, p2d_on_nodes: torch.Tensor, is_candidate: torch.Tensor, p_stop: torch.Tensor,
             node_mask: torch.Tensor) -> torch.Tensor:
        """Eq. (9): p_hat = W_g p_g + (1 - W_g) [p_backtrack; p2d]. p2d_on_nodes (B, V) holds the local
        probabilities of the candidate nodes; the other nodes take the local STOP probability p_stop (B,)
        as their backtracking mass."""
        w = torch.sigmoid(self.w_g)
        local = torch.where(is_candidate, p2d_on_nodes, p_stop[:, None].expand_as(p2d_on_nodes)) * node_mask
        return w * p_g + (1 - w) * local
