"""The table and the sign tests of experiments/compare_views.sh's arms, read back from its output folder (the
figures of docs/results/navigation.md, "The volume against the views"): every arm's SR by seed, the means over the
seeds it has, the SR with its features zeroed; then the learned VER against the learned views and the oracle VER
against the oracle views, and every arm against the vision-free one, seed by seed (the exact sign test of
diagnostics/paired_sr.py).

    python diagnostics/compare_views.py                                   # R2R, out/experiments/compare_views
    python diagnostics/compare_views.py --dataset reverie                 # REVERIE: SR and RGS
"""
from __future__ import annotations

import argparse

from ver_sim.results import views_table


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default="out/experiments/compare_views", help="compare_views.sh's OUT")
    ap.add_argument("--dataset", choices=("r2r", "reverie"), default="r2r")
    args = ap.parse_args(argv)
    rows, tests = views_table(args.root, args.dataset)
    if len(rows) == 2:
        raise SystemExit(f"{args.root}: no arm's evaluation on {args.dataset} (run experiments/compare_views.sh first)")
    print("\n".join(rows))
    print()
    print("\n".join(tests))


if __name__ == "__main__":
    main()
