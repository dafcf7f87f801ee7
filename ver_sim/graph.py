"""The navigation graph of a scan, built as the simulator and DUET build it.

Edge (i, j) iff included[i] and included[j] and unobstructed[i][j]; weight = 3D Euclidean distance of
the camera centres (Matterport3DSimulator `tasks/R2R/utils.py:load_nav_graphs`, DUET `utils/data.py`).
Excluded viewpoints are not nodes.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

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


SHAPE_ROWS = (("viewpoints per scan, mean", "vp_mean"), ("viewpoints per scan, median", "vp_median"),
        ("viewpoints per scan, max", "vp_max"), ("scans spanning more than 2.5 m of height (%)", "span_2.5"),
        ("scans spanning more than 5 m of height (%)", "span_5"), ("edges climbing more than 0.5 m (%)", "climb"),
        ("mean degree", "degree"), ("mean edge length (m)", "edge_m"))


def shape_stats(folder: str | Path) -> dict:
    """The shape of the graphs of every `<scan>_connectivity.json` in folder, over the included viewpoints and the
    unobstructed pairs between them: viewpoints per scan (vp_mean, vp_median, vp_max); the share of scans whose
    viewpoint heights span more than 2.5 m (span_2.5: more than one storey) and 5 m (span_5); the share of edges
    climbing more than 0.5 m (climb: stairs); the mean degree (twice the edges over the viewpoints, every scan
    pooled); the mean edge length in metres (diagnostics/graph_stats.py --compare prints two folders side by side)."""
    files = sorted(Path(folder).glob("*_connectivity.json"))
    if not files:
        raise FileNotFoundError(f"{folder}: no <scan>_connectivity.json files: give a connectivity folder")
    return shape_stats_of(NavGraph.from_file(f, f.name.split("_")[0]) for f in files)


def shape_stats_of(graphs) -> dict:
    """shape_stats of NavGraphs (an iterable)."""
    counts, spans, lengths, climbs = [], [], [], []
    nodes = edges = 0
    for ng in graphs:
        g = ng.graph
        z = np.array([g.nodes[v]["position"][2] for v in g.nodes])
        counts.append(g.number_of_nodes())
        spans.append(float(z.max() - z.min()) if len(z) else 0.0)
        for a, b, w in g.edges(data="weight"):
            lengths.append(w)
            climbs.append(abs(float(g.nodes[a]["position"][2] - g.nodes[b]["position"][2])))
        nodes, edges = nodes + g.number_of_nodes(), edges + g.number_of_edges()
    spans, climbs = np.array(spans), np.array(climbs)
    return {"scans": len(counts), "vp_mean": float(np.mean(counts)), "vp_median": float(np.median(counts)),
            "vp_max": int(np.max(counts)), "span_2.5": 100.0 * float((spans > 2.5).mean()),
            "span_5": 100.0 * float((spans > 5.0).mean()),
            "climb": 100.0 * float((climbs > 0.5).mean()) if len(climbs) else 0.0,
            "degree": 2.0 * edges / max(nodes, 1), "edge_m": float(np.mean(lengths)) if lengths else 0.0}


def shape_table(real: dict, gen: dict) -> str:
    """shape_stats of two sets as a markdown table, with the ratio generated / real."""
    lines = [f"| statistic | real ({real['scans']} scans) | generated ({gen['scans']} scans) | generated / real |",
             "|---|---|---|---|"]
    for name, key in SHAPE_ROWS:
        r, g = real[key], gen[key]
        ratio = f"{g / r:.2f}" if r else "-"
        lines.append(f"| {name} | {r:.2f} | {g:.2f} | {ratio} |")
    return "\n".join(lines) + "\n"
