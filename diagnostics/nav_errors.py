"""Where closed-loop R2R episodes leave the reference path, and whether they recover.

For each result (evaluate.py's NAME_metrics.json and NAME_trajectories.json under one prefix) every episode is
put in the class of its first departure from the reference path (the path teacher's labels):
- "stops on the path, at the goal": walks the reference to its end and stops there;
- "stops on the path, early": stops at a reference viewpoint before the last;
- "walks past the goal": reaches the last reference viewpoint and moves on;
- "leaves at the first step" / "leaves at step k" (k >= 1, an inner viewpoint of the reference): moves to a viewpoint
  that is not the next of the reference. Inner departures are split by the turn the reference makes there (straight,
  which the instruction does not name, or left / right / around, which it does: `instructions.compose` writes a
  clause for every turn that is not straight) and by whether the agent's pick lies in the same turn sector as the
  reference's edge (the right turn, the wrong edge of it) or in another (the turn misread).
For each class: the episodes in it, their share, and the SR of those episodes (a departure the agent recovers from
still succeeds); for the departures by a move, also the share whose pick costs no detour to the goal (the walk on the
graph from the departure viewpoint through the pick to the goal is at most DETOUR metres longer than its shortest
walk: another way as short as the reference's) and their SR, and the median detour of the class. Sectors and turns are those of the generator (`instructions._turn`, 35 and 135 degrees), from the
heading of arrival (the start heading at the first step).

    python diagnostics/nav_errors.py --data out/nav40x --split val_unseen out/runsX/A/eval_r2r/ver_oracle
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ver_sim.episodes import dataset_file
from ver_sim.results import CLASSES, Graphs, add_result_args, departure, read_episodes, read_result

DETOUR = 0.5      # metres: a pick within this of the shortest walk to the goal is another way, not a wrong turn


def table(root: Path, split: str, prefix: str) -> dict[str, list[tuple[float, float | None]]]:
    """class -> (the per-episode SR (0 or 100), the pick's detour or None) of the episodes in it."""
    recs = {r["path_id"]: r for r in read_episodes(dataset_file(root, "r2r", split), "R2R episodes")}
    metrics, trajs = read_result(prefix)
    graphs = Graphs(root)
    out: dict[str, list[tuple[float, float | None]]] = {c: [] for c in CLASSES}
    for iid, m in metrics.items():
        rec = recs.get(int(iid.split("_")[0]))
        if rec is None or iid not in trajs:
            raise SystemExit(f"{prefix}: instruction {iid} is not an R2R {split} episode of {root} with a "
                             "trajectory (evaluate the same benchmark and split)")
        walk = [p[0] for p in trajs[iid]]
        walk = [v for i, v in enumerate(walk) if i == 0 or v != walk[i - 1]]
        cls, detour = departure(graphs[rec["scan"]], rec["path"], rec["heading"], walk)
        out[cls].append((m["sr"], detour))
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_result_args(ap, "the benchmark root (R2R/, connectivity/)")
    args = ap.parse_args(argv)
    res = {p: table(Path(args.data), args.split, p) for p in args.results}
    print("| first departure from the reference | " + " | ".join(
        f"{p}: share / SR | no detour: share of the class / SR; median detour (m)" for p in args.results) + " |")
    print("|---|" + "---|---|" * len(args.results))
    sr = lambda xs: f"{sum(x[0] for x in xs) / len(xs):.1f}" if xs else "—"      # noqa: E731
    for c in CLASSES:
        cells = []
        for p in args.results:
            rows, n = res[p][c], sum(len(v) for v in res[p].values())
            cells.append(f"{100 * len(rows) / n:.1f}% ({len(rows)}) / {sr(rows)}")
            moved = [x for x in rows if x[1] is not None]
            short = [x for x in moved if x[1] <= DETOUR]
            med = float(np.median([x[1] for x in moved])) if moved else 0.0
            cells.append(f"{100 * len(short) / len(moved):.1f}% / {sr(short)}; {med:.2f}" if moved else "—")
        print(f"| {c} | " + " | ".join(cells) + " |")
    return {p: {c: len(v) for c, v in r.items()} for p, r in res.items()}


if __name__ == "__main__":
    main()
