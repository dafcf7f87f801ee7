"""Navigation-graph statistics of procedural houses against the real Matterport3D graphs of ../shared/data/mp3d.

    python diagnostics/graph_stats.py [--houses 20] [--seed 0] [--bench out/nav40] [--pass-through 0.1]
    python diagnostics/graph_stats.py --compare REAL_CONNECTIVITY GENERATED_CONNECTIVITY
    python diagnostics/graph_stats.py --compare REAL_CONNECTIVITY --shape mp3d --houses 90 --seed 2 [--spread]

Per source: viewpoints per scan, mean degree (and the lowest scan's), the share of pass-through edges (an edge
walking within 0.1 m / 0.3 m of a viewpoint joined to both its ends), edge length, and, from R2R episode files, the
reference paths' hops and metres and the share of tied steps (also on 300 random shortest paths of 3-6 hops) (another neighbour on a path to the goal at most
5 cm longer: an ambiguous teacher) (the real R2R train subset beside the procedural benchmark's train split).

`--compare` prints the shape of two folders of connectivity files side by side instead (the real ones, say all 90
of the Matterport3D Simulator's `connectivity/`, against a generated benchmark's): over the included viewpoints and
the unobstructed pairs between them (with one folder, against `--houses` procedural houses of `--shape` and
`--seed`, made in memory), viewpoints per scan (mean, median, max); the share of scans whose viewpoint
heights span more than 2.5 m (more than one storey) and more than 5 m; the share of edges climbing more than 0.5 m
(stairs); the mean degree (twice the edges over the viewpoints, every scan pooled); the mean edge length; and the
ratio generated / real; with `--spread`, each set's 90% bootstrap interval (its scans drawn again with
replacement): how far another draw of as many scans of the same kind could fall.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "mp3d"

def pass_through_share(g, radius: float) -> float:
    """Share of a graph's edges that walk within `radius` of a common neighbour (viewpoints.pass_through)."""
    from ver_sim.scene.viewpoints import pass_through

    nodes = list(g.graph.nodes)
    index = {v: i for i, v in enumerate(nodes)}
    adj = np.zeros((len(nodes), len(nodes)), dtype=bool)
    for a, b in g.graph.edges:
        adj[index[a], index[b]] = adj[index[b], index[a]] = True
    pos = np.array([g.position(v) for v in nodes])
    return pass_through(pos, adj, radius).sum() / max(adj.sum(), 1)


def graph_row(graphs) -> dict:
    deg = [2 * g.graph.number_of_edges() / g.graph.number_of_nodes() for g in graphs]
    lengths = np.concatenate([[d["weight"] for _, _, d in g.graph.edges(data=True)] for g in graphs])
    nodes = [g.graph.number_of_nodes() for g in graphs]
    return {"scans": len(graphs), "viewpoints": f"{np.mean(nodes):.1f}", "mean_degree": f"{np.mean(deg):.2f}",
            "lowest_scan_degree": f"{np.min(deg):.2f}",
            "pass_through_edges": " / ".join(f"{100 * np.mean([pass_through_share(g, r) for g in graphs]):.1f}%"
                                             for r in (0.1, 0.3)),
            "edge_m": f"{np.mean(lengths):.2f} (median {np.median(lengths):.2f})",
            "tied_random_paths": f"{100 * random_path_ties(graphs):.1f}%"}


def _ties(G, path: list[str], tol: float) -> tuple[int, int]:
    """(tied steps, steps) of one path on the networkx graph G: a step is tied when another neighbour is on
    a path to the path's end at most `tol` metres longer."""
    import networkx as nx

    dist = nx.single_source_dijkstra_path_length(G, path[-1], weight="weight")
    tied = sum(any(c != b and dist[c] + G.edges[a, c]["weight"] <= dist[a] + tol for c in G.neighbors(a))
               for a, b in zip(path[:-1], path[1:]))
    return tied, len(path) - 1


def tied_steps(records, graphs, tol: float = 0.05) -> float:
    """Share of reference-path steps where another neighbour is on a path to the goal at most `tol` metres
    longer: a teacher that may as well have gone there (an ambiguous label)."""
    counts = [_ties(graphs[r["scan"]].graph, r["path"], tol) for r in records if r["scan"] in graphs]
    return sum(c[0] for c in counts) / max(sum(c[1] for c in counts), 1)


def random_path_ties(graphs, n: int = 300, tol: float = 0.05, seed: int = 0) -> float:
    """tied_steps on n random shortest paths of 3-6 hops (R2R's lengths), for graphs without episodes."""
    import networkx as nx

    rng = np.random.default_rng(seed)
    counts = []
    for g in graphs:
        G, nodes = g.graph, list(g.graph.nodes)
        for _ in range(n // len(graphs) + 1):
            paths = nx.single_source_dijkstra_path(G, nodes[rng.integers(len(nodes))], weight="weight")
            ends = [t for t, p in paths.items() if 3 <= len(p) - 1 <= 6]
            if ends:
                counts.append(_ties(G, paths[ends[rng.integers(len(ends))]], tol))
    return sum(c[0] for c in counts) / max(sum(c[1] for c in counts), 1)


def path_row(records, graphs) -> dict:
    hops = [len(r["path"]) - 1 for r in records]
    metres = [sum(graphs[r["scan"]].graph.edges[a, b]["weight"] for a, b in zip(r["path"][:-1], r["path"][1:]))
              for r in records if r["scan"] in graphs]
    return {"paths": len(records), "hops": f"{np.mean(hops):.2f} ({min(hops)}-{max(hops)})",
            "path_m": f"{np.mean(metres):.2f} (median {np.median(metres):.2f})",
            "tied_steps": f"{100 * tied_steps(records, graphs):.1f}%"}


def main(argv=None) -> dict | None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--houses", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bench", default="out/nav40", help="a procedural benchmark for the R2R path statistics")
    ap.add_argument("--pass-through", type=float, help="the generator's pass-through radius, metres (default "
                                                         "viewpoints.PASS_THROUGH; 0 keeps every edge)")
    ap.add_argument("--compare", nargs="+", metavar="FOLDER",
                    help="REAL [GENERATED]: folders of <scan>_connectivity.json, their shape side by side (see above), "
                         "nothing else; without GENERATED, --houses houses of --shape and --seed")
    ap.add_argument("--shape", choices=("small", "mp3d"), default="small",
                    help="the procedural houses' shape (ver_sim/scene/shapes.py)")
    ap.add_argument("--spread", action="store_true",
                    help="with --compare: each set's 90%% bootstrap interval over the draw of its scans (2000 draws)")
    args = ap.parse_args(argv)
    if args.compare:
        import sys

        from ver_sim.graph import NavGraph, scan_shapes, shape_spread, shape_stats, shape_table, stats_of_shapes
        from ver_sim.scene.procedural import to_formats
        from ver_sim.scene.shapes import generate

        if len(args.compare) > 2:
            ap.error("--compare takes one or two folders (REAL [GENERATED])")
        try:
            real = shape_stats(args.compare[0], rows=True)
            gen = (shape_stats(args.compare[1], rows=True) if len(args.compare) == 2 else scan_shapes(
                NavGraph(to_formats(h)[2], h.scan) for h in (generate(args.seed, i, args.shape) for i in range(args.houses))))
        except FileNotFoundError as e:
            print(f"error: {e}", file=sys.stderr)
            raise SystemExit(2)
        spread = (shape_spread(real), shape_spread(gen)) if args.spread else None
        real, gen = stats_of_shapes(real), stats_of_shapes(gen)
        print(shape_table(real, gen, spread), end="")
        return {"real": real, "generated": gen, "spread": spread}
    if args.pass_through is not None:
        import ver_sim.scene.procedural as procedural
        from ver_sim.scene.viewpoints import pass_through

        procedural.pass_through = lambda pos, adj: pass_through(pos, adj, args.pass_through)
    from ver_sim.graph import NavGraph
    from ver_sim.scene.connectivity import read_connectivity
    from ver_sim.scene.procedural import to_formats
    from ver_sim.scene.shapes import generate

    rows = {}
    if (REAL / "connectivity").is_dir():
        real = {p.name.split("_")[0]: NavGraph(read_connectivity(p), p.name.split("_")[0])
                for p in sorted((REAL / "connectivity").glob("*_connectivity.json"))}
        rows["Matterport3D (3 real scans)"] = graph_row(list(real.values()))
        sub = REAL / "r2r" / "R2R_train_subset.json"
        if sub.exists():
            rows["Matterport3D (3 real scans)"].update(path_row(json.loads(sub.read_text()), real))
    houses = [generate(args.seed, i, args.shape) for i in range(args.houses)]
    procedural = [NavGraph(to_formats(h)[2], h.scan) for h in houses]
    rows[f"procedural, {args.houses} houses of seed {args.seed}"] = graph_row(procedural)
    bench = Path(args.bench)
    if (bench / "R2R" / "R2R_train.json").exists():
        recs = json.loads((bench / "R2R" / "R2R_train.json").read_text())
        graphs = {s: NavGraph(read_connectivity(bench / "connectivity" / f"{s}_connectivity.json"), s)
                  for s in sorted({r["scan"] for r in recs})}
        rows[f"procedural, {bench.name} train ({len(graphs)} houses)"] = {**graph_row(list(graphs.values())),
                                                                        **path_row(recs, graphs)}
    cols = ["scans", "viewpoints", "mean_degree", "lowest_scan_degree", "pass_through_edges", "edge_m",
            "tied_random_paths", "paths", "hops", "path_m", "tied_steps"]
    print("| source | " + " | ".join(cols) + " |")
    print("|---|" + "---|" * len(cols))
    for name, r in rows.items():
        print(f"| {name} | " + " | ".join(str(r.get(c, "")) for c in cols) + " |")


if __name__ == "__main__":
    main()
