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


def shape_stats(folder: str | Path, rows: bool = False):
    """The shape of the graphs of every `<scan>_connectivity.json` in folder, over the included viewpoints and the
    unobstructed pairs between them: viewpoints per scan (vp_mean, vp_median, vp_max); the share of scans whose
    viewpoint heights span more than 2.5 m (span_2.5: more than one storey) and 5 m (span_5); the share of edges
    climbing more than 0.5 m (climb: stairs); the mean degree (twice the edges over the viewpoints, every scan
    pooled); the mean edge length in metres (diagnostics/graph_stats.py --compare prints two folders side by side).
    `rows`: the per-scan rows (scan_shapes) instead, for shape_spread."""
    files = sorted(Path(folder).glob("*_connectivity.json"))
    if not files:
        raise FileNotFoundError(f"{folder}: no <scan>_connectivity.json files: give a connectivity folder")
    out = scan_shapes(NavGraph.from_file(f, f.name.split("_")[0]) for f in files)
    return out if rows else stats_of_shapes(out)


def scan_shapes(graphs) -> np.ndarray:
    """(scans, 5) float64, a row a NavGraph: viewpoints, height span (m), edges, edges climbing more than 0.5 m,
    the edges' summed length (m). Every statistic of shape_stats is a function of these rows."""
    out = []
    for ng in graphs:
        g = ng.graph
        z = np.array([g.nodes[v]["position"][2] for v in g.nodes])
        climb = sum(abs(float(g.nodes[a]["position"][2] - g.nodes[b]["position"][2])) > 0.5 for a, b in g.edges)
        out.append((g.number_of_nodes(), float(z.max() - z.min()) if len(z) else 0.0, g.number_of_edges(), climb,
                    sum(w for _, _, w in g.edges(data="weight"))))
    return np.array(out, dtype=np.float64).reshape(-1, 5)


def stats_of_shapes(rows: np.ndarray) -> dict:
    """shape_stats from scan_shapes' rows."""
    n, span, edges, climb, length = rows.T
    e = edges.sum()
    return {"scans": len(rows), "vp_mean": float(n.mean()), "vp_median": float(np.median(n)), "vp_max": int(n.max()),
            "span_2.5": 100.0 * float((span > 2.5).mean()), "span_5": 100.0 * float((span > 5.0).mean()),
            "climb": 100.0 * float(climb.sum() / e) if e else 0.0, "degree": 2.0 * float(e / max(n.sum(), 1)),
            "edge_m": float(length.sum() / e) if e else 0.0}


def shape_stats_of(graphs) -> dict:
    """shape_stats of NavGraphs (an iterable)."""
    return stats_of_shapes(scan_shapes(graphs))


def shape_spread(rows: np.ndarray, draws: int = 2000, seed: int = 0, level: float = 0.9) -> dict:
    """{statistic: (low, high)}: the central `level` interval of each shape statistic over `draws` bootstrap
    resamples of the scans (drawn with replacement, as many as there are): how far a set of this many scans of the
    same kind can fall from this one by the draw of its scans alone."""
    rng = np.random.default_rng(seed)
    picks = [stats_of_shapes(rows[rng.integers(0, len(rows), len(rows))]) for _ in range(draws)]
    q = (100 * (1 - level) / 2, 100 * (1 + level) / 2)
    return {key: tuple(float(v) for v in np.percentile([p[key] for p in picks], q)) for _, key in SHAPE_ROWS}


def shape_table(real: dict, gen: dict, spread: tuple[dict, dict] | None = None) -> str:
    """shape_stats of two sets as a markdown table, with the ratio generated / real; with `spread` (shape_spread of
    each set), each set's 90% bootstrap interval beside its figure."""
    head = f"| statistic | real ({real['scans']} scans) | generated ({gen['scans']} scans) | generated / real |"
    if spread:
        head += " real, 90% over its scans' draw | generated, 90% |"
    lines = [head, "|---|---|---|---|" + ("---|---|" if spread else "")]
    for name, key in SHAPE_ROWS:
        r, g = real[key], gen[key]
        ratio = f"{g / r:.2f}" if r else "-"
        line = f"| {name} | {r:.2f} | {g:.2f} | {ratio} |"
        if spread:
            line += "".join(f" {lo:.2f}-{hi:.2f} |" for lo, hi in (spread[0][key], spread[1][key]))
        lines.append(line)
    return "\n".join(lines) + "\n"
