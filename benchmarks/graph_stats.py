"""Navigation-graph statistics of procedural houses against the real Matterport3D graphs of ../shared/data/mp3d.

    python benchmarks/graph_stats.py [--houses 20] [--seed 0] [--bench out/nav40]

Per source: viewpoints per scan, mean degree (and the lowest scan's), edge length, and, from R2R episode files,
the reference paths' hops and metres (the real R2R train subset beside the procedural benchmark's train split).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "mp3d"


def graph_row(graphs) -> dict:
    deg = [2 * g.graph.number_of_edges() / g.graph.number_of_nodes() for g in graphs]
    lengths = np.concatenate([[d["weight"] for _, _, d in g.graph.edges(data=True)] for g in graphs])
    nodes = [g.graph.number_of_nodes() for g in graphs]
    return {"scans": len(graphs), "viewpoints": f"{np.mean(nodes):.1f}", "mean_degree": f"{np.mean(deg):.2f}",
            "lowest_scan_degree": f"{np.min(deg):.2f}",
            "edge_m": f"{np.mean(lengths):.2f} (median {np.median(lengths):.2f})"}


def path_row(records, graphs) -> dict:
    hops = [len(r["path"]) - 1 for r in records]
    metres = [sum(graphs[r["scan"]].graph.edges[a, b]["weight"] for a, b in zip(r["path"][:-1], r["path"][1:]))
              for r in records if r["scan"] in graphs]
    return {"paths": len(records), "hops": f"{np.mean(hops):.2f} ({min(hops)}-{max(hops)})",
            "path_m": f"{np.mean(metres):.2f} (median {np.median(metres):.2f})"}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--houses", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bench", default="out/nav40", help="a procedural benchmark for the R2R path statistics")
    args = ap.parse_args(argv)
    from ver_sim.graph import NavGraph
    from ver_sim.scene.connectivity import read_connectivity
    from ver_sim.scene.procedural import generate_house, to_formats

    rows = {}
    if (REAL / "connectivity").is_dir():
        real = {p.name.split("_")[0]: NavGraph(read_connectivity(p), p.name.split("_")[0])
                for p in sorted((REAL / "connectivity").glob("*_connectivity.json"))}
        rows["Matterport3D (3 real scans)"] = graph_row(list(real.values()))
        sub = REAL / "r2r" / "R2R_train_subset.json"
        if sub.exists():
            rows["Matterport3D (3 real scans)"].update(path_row(json.loads(sub.read_text()), real))
    houses = [generate_house(args.seed, i) for i in range(args.houses)]
    procedural = [NavGraph(to_formats(h)[2], h.scan) for h in houses]
    rows[f"procedural, {args.houses} houses of seed {args.seed}"] = graph_row(procedural)
    bench = Path(args.bench)
    if (bench / "R2R" / "R2R_train.json").exists():
        recs = json.loads((bench / "R2R" / "R2R_train.json").read_text())
        graphs = {s: NavGraph(read_connectivity(bench / "connectivity" / f"{s}_connectivity.json"), s)
                  for s in sorted({r["scan"] for r in recs})}
        rows[f"procedural, {bench.name} train ({len(graphs)} houses)"] = {**graph_row(list(graphs.values())),
                                                                        **path_row(recs, graphs)}
    cols = ["scans", "viewpoints", "mean_degree", "lowest_scan_degree", "edge_m", "paths", "hops", "path_m"]
    print("| source | " + " | ".join(cols) + " |")
    print("|---|" + "---|" * len(cols))
    for name, r in rows.items():
        print(f"| {name} | " + " | ".join(str(r.get(c, "")) for c in cols) + " |")


if __name__ == "__main__":
    main()
