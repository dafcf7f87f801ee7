"""Occupancy head (§3.1 "Multi-task Learning"): an MLP per voxel, one per level -> 17 class logits."""
from __future__ import annotations

from torch import nn

from ver_sim.categories import NUM_CLASSES


class OccupancyHead(nn.Module):
    """[(B, C, Z, Y, X)] per level -> [(B, 17, Z, Y, X)] logits per level (class 0 = empty)."""

    def __init__(self, dim: int, n_levels: int):
        super().__init__()
        self.mlps = nn.ModuleList(
            nn.Sequential(nn.Conv3d(dim, dim, 1), nn.ReLU(inplace=True), nn.Conv3d(dim, NUM_CLASSES, 1)) for _ in range(n_levels))

    def forward(self, volumes):
        return [mlp(v) for mlp, v in zip(self.mlps, volumes)]
