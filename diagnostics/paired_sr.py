"""Paired comparison of two agents' success on the same instructions: the exact two-sided sign test.

Two results of scripts/evaluate.py on one split (NAME_metrics.json: per episode, `sr` is 100 or 0) are paired by
instruction; only the instructions where exactly one agent succeeds count (b and c), and under "no difference"
each of those goes either way with probability 1/2, so p = min(1, 2 P[Binomial(b + c, 1/2) <= min(b, c)])
(McNemar's exact test). Every p-value of a sign test in benchmarks/RESULTS.md is this one.

    python benchmarks/paired_sr.py A_metrics.json B_metrics.json [--metric sr]
"""
from __future__ import annotations

import argparse
import json
from math import comb
from pathlib import Path


def successes(path: Path, metric: str = "sr") -> dict[str, bool]:
    """instr_id -> success of one evaluate.py metrics file; a file without per-episode results or the metric is a
    clear error."""
    try:
        per = json.loads(Path(path).read_text())["per_episode"]
    except FileNotFoundError:
        raise SystemExit(f"{path}: no such file (give evaluate.py's NAME_metrics.json)") from None
    except (json.JSONDecodeError, KeyError, TypeError):
        raise SystemExit(f"{path}: not an evaluate.py metrics file (no 'per_episode' table)") from None
    out = {}
    for k, v in per.items():
        if not isinstance(v, dict) or metric not in v:
            raise SystemExit(f"{path}: episode {k} has no '{metric}' (metrics there: {sorted(v) if isinstance(v, dict) else v})")
        out[k] = float(v[metric]) > 0
    return out


def sign_test(only_a: int, only_b: int) -> float:
    """Exact two-sided p of the sign test on the discordant pairs."""
    n = only_a + only_b
    if n == 0:
        return 1.0
    k = min(only_a, only_b)
    return min(1.0, 2 * sum(comb(n, i) for i in range(k + 1)) / 2 ** n)


def compare(a: dict[str, bool], b: dict[str, bool], names=("A", "B")) -> dict:
    if a.keys() != b.keys():
        missing = sorted(a.keys() ^ b.keys())
        raise SystemExit(f"{names[0]} and {names[1]} score different instructions ({len(missing)} in one only, e.g. "
                         f"{missing[:3]}): evaluate both on the same split and --scans")
    only_a = sum(a[k] and not b[k] for k in a)
    only_b = sum(b[k] and not a[k] for k in a)
    return {"episodes": len(a), "sr_a": 100 * sum(a.values()) / len(a), "sr_b": 100 * sum(b.values()) / len(b),
            "only_a": only_a, "only_b": only_b, "p": sign_test(only_a, only_b)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--metric", default="sr", help="a per-episode success field (sr, or osr, rgs on REVERIE)")
    args = ap.parse_args(argv)
    r = compare(successes(args.a, args.metric), successes(args.b, args.metric), (args.a, args.b))
    print(f"{r['episodes']} instructions: {args.metric} A {r['sr_a']:.2f}, B {r['sr_b']:.2f}; only A {r['only_a']}, "
          f"only B {r['only_b']}; two-sided sign test p = {r['p']:.2g}")
    return r


if __name__ == "__main__":
    main()
