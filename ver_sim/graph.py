"""The navigation graph of a scan, built as the simulator and DUET build it.

Edge (i, j) iff included[i] and included[j] and unobstructed[i][j]; weight = 3D Euclidean distance of
the camera centres (Matterport3DSimulator `tasks/R2R/utils.py:load_nav_graphs`, DUET `utils/data.py`).
Excluded viewpoints are not nodes.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import networkx as nx
import numpy as np

from .geometry import relative_heading_elevation
from .scene.connectivity import Connectivity


@dataclass(frozen=True)
class Neighbour:
    viewpoint: str
    position: np.ndarray     # [3] world
    rel_heading: float       # radians, positive to the right (simulator)
    rel_elevation: float
    distance: float          # 3D metres


class NavGraph:
    def __init__(self, conn: Connectivity, scan: str = ""):
        self.scan = scan
        g = nx.Graph()
        pos = conn.positions
        ids = conn.image_ids
        for i, vid in enumerate(ids):
            if conn.included[i]:
                g.add_node(vid, position=pos[i])
        n = len(ids)
        for i in range(n):
            if not conn.included[i]:
                continue
            for j in range(i + 1, n):
                if conn.included[j] and conn.unobstructed[i, j]:
                    g.add_edge(ids[i], ids[j], weight=float(np.linalg.norm(pos[i] - pos[j])))
        self.graph = g

    @classmethod
    def from_file(cls, path, scan: str = "") -> "NavGraph":
        from .scene.connectivity import read_connectivity

        return cls(read_connectivity(path), scan)

    # ---- queries -----------------------------------------------------------------------
    @property
    def viewpoints(self) -> list[str]:
        return list(self.graph.nodes)

    def __contains__(self, vid: str) -> bool:
        return vid in self.graph

    def position(self, vid: str) -> np.ndarray:
        return self.graph.nodes[vid]["position"]

    @cached_property
    def distances(self) -> dict[str, dict[str, float]]:
        """All-pairs shortest path lengths (Dijkstra on `weight`)."""
        return dict(nx.all_pairs_dijkstra_path_length(self.graph, weight="weight"))

    @cached_property
    def paths(self) -> dict[str, dict[str, list[str]]]:
        return dict(nx.all_pairs_dijkstra_path(self.graph, weight="weight"))

    def distance(self, a: str, b: str) -> float:
        try:
            return self.distances[a][b]
        except KeyError:
            raise KeyError(f"scan {self.scan}: no path between viewpoints {a} and {b}") from None

    def shortest_path(self, a: str, b: str) -> list[str]:
        """Viewpoints from a to b, both included."""
        return self.paths[a][b]

    def path_length(self, path: list[str]) -> float:
        """Sum of edge weights along `path`; consecutive viewpoints must be adjacent."""
        total = 0.0
        for u, v in zip(path[:-1], path[1:]):
            if u == v:
                continue
            if not self.graph.has_edge(u, v):
                raise ValueError(f"scan {self.scan}: viewpoints {u} and {v} are not joined by an edge")
            total += self.graph.edges[u, v]["weight"]
        return total

    def neighbours(self, vid: str, heading: float = 0.0, elevation: float = 0.0) -> list[Neighbour]:
        """Adjacent viewpoints with the simulator's relative heading, elevation and distance."""
        p = self.position(vid)
        out = []
        for nb in self.graph.neighbors(vid):
            q = self.position(nb)
            h, e, d = relative_heading_elevation(p, q, heading, elevation)
            out.append(Neighbour(nb, q, h, e, d))
        return out

    def is_connected(self) -> bool:
        return self.graph.number_of_nodes() > 0 and nx.is_connected(self.graph)

    def mean_degree(self) -> float:
        n = self.graph.number_of_nodes()
        return 2.0 * self.graph.number_of_edges() / n if n else 0.0
