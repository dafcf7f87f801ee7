"""Where R4R agents stop: SR split by goal near or far from the start, hops walked, stops at the first half's end.

An R4R instruction joins two R2R instructions (its record's `first_path_id` and `second_path_id`). For each agent
result (evaluate.py's NAME_metrics.json and NAME_trajectories.json under one prefix) this prints:
- SR and nDTW on the instructions whose goal lies within 3 m of the start on the graph (stopping at once succeeds)
  and on the others;
- the mean hops walked against the reference's;
- the share of stops within 3 m of the end of the first joined R2R path.

    python diagnostics/r4r_stops.py --data out/nav40p --split val_unseen \\
        out/runs2285/baselines_r4r/random out/runs2285/nav_oracle_r4r_ft/eval_r4r/ver_oracle_r4r_ft
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ver_sim.episodes import dataset_file
from ver_sim.metrics import ERROR_MARGIN  # (R2R's 3 m success radius)
from ver_sim.results import Graphs, add_result_args, read_episodes, read_result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_result_args(ap, "the benchmark root (R2R/, R4R/, connectivity/)")
    args = ap.parse_args(argv)
    root = Path(args.data)
    r4r = {r["path_id"]: r for r in read_episodes(dataset_file(root, "r4r", args.split), "R4R episodes")}
    r2r = {r["path_id"]: r for r in read_episodes(dataset_file(root, "r2r", args.split), "R2R episodes")}
    graphs = Graphs(root)

    rows = []
    for prefix in args.results:
        metrics, trajs = read_result(prefix)
        near, far, hops, ref_hops, at_first = [], [], [], [], []
        for iid, m in metrics.items():
            rec = r4r.get(int(iid.split("_")[0]))
            if rec is None or iid not in trajs:
                raise SystemExit(f"{prefix}: instruction {iid} is not an R4R {args.split} episode of {root} "
                                 f"with a trajectory (evaluate the same benchmark and split)")
            g = graphs[rec["scan"]]
            (near if g.distance(rec["path"][0], rec["path"][-1]) <= ERROR_MARGIN else far).append(m)
            walk = trajs[iid]
            hops.append(len(walk) - 1)
            ref_hops.append(len(rec["path"]) - 1)
            first = r2r.get(rec["first_path_id"])
            if first is None:
                raise SystemExit(f"{dataset_file(root, 'r2r', args.split)}: no path_id {rec['first_path_id']} "
                                 f"(the first_path_id of R4R path {rec['path_id']})")
            at_first.append(g.distance(walk[-1][0], first["path"][-1]) <= ERROR_MARGIN)

        # ver_sim.metrics keeps per-episode SR in percent (0 or 100) and nDTW in percent
        sr, nd = ([np.mean([m[k] for m in ms]) for ms in (near, far)] for k in ("sr", "ndtw"))
        rows.append(f"| {Path(prefix).name} | {sr[0]:.1f} ({len(near)}) | {sr[1]:.1f} ({len(far)}) | "
                    f"{nd[0]:.1f} / {nd[1]:.1f} | {np.mean(hops):.1f} / {np.mean(ref_hops):.1f} | "
                    f"{100 * np.mean(at_first):.1f}% |")
    print("| result | SR, goal near the start | SR, the others | nDTW near / others | hops walked / reference "
          "| stops near the first half's end |")
    print("|---|---|---|---|---|---|")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
