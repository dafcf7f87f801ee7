"""Paired comparison of two agents' success on the same instructions: the exact two-sided sign test.

Two results of scripts/evaluate.py on one split (NAME_metrics.json: per episode, `sr` is 100 or 0) are paired by
instruction; only the instructions where exactly one agent succeeds count (b and c), and under "no difference"
each of those goes either way with probability 1/2, so p = min(1, 2 P[Binomial(b + c, 1/2) <= min(b, c)])
(McNemar's exact test). Every p-value of a sign test in docs/notebook/RESULTS.md is this one.

    python diagnostics/paired_sr.py A_metrics.json B_metrics.json [--metric sr]
"""
from __future__ import annotations

import argparse

from ver_sim.results import paired


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--metric", default="sr", help="a per-episode success field (sr, or osr, rgs on REVERIE)")
    args = ap.parse_args(argv)
    return paired(args.a, args.b, args.metric)


if __name__ == "__main__":
    main()
