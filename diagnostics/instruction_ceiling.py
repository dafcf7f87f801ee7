"""How far do the procedural R2R instructions determine their goal? The success ceiling of an ideal follower.

    python diagnostics/instruction_ceiling.py --data out/nav40p --split val_unseen [--scans A,B] [--json OUT]

The instruction generator (ver_sim/episodes/instructions.py) says the first turn, the rooms entered,
the turns that are not straight, some objects passed, and the goal's nearest object and room. It does
not say how far to walk, and a turn names a 90-degree sector in which two or three edges can lie. For
every instruction this script parses those mentions back from the text and lists the goals an
ideal follower could not tell apart from the true one: every viewpoint v of the house whose shortest
path from the start fits the generator's rule for R2R paths (4-7 viewpoints, 5-20 m) and whose facts,
computed exactly as the generator computes them (the same rooms, turns, landmarks and goal object, from
the same start heading), could have produced the same text. An agent that knows every room and object
perfectly and picks among those goals at random succeeds (ends within 3 m of the goal) with probability
(consistent goals within 3 m) / (consistent goals): the mean of that is the ceiling of this table, an
upper bound for an agent without a better prior than the path rule. The reference path is always
consistent (the script checks it: a parser that misreads the text stops with the instruction).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from ver_sim.episodes.ceiling import ceiling


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="val_unseen")
    ap.add_argument("--scans", help="comma-separated scans (default: every scan of the split)")
    ap.add_argument("--json", help="write the figures here too")
    args = ap.parse_args(argv)
    out = ceiling(args.data, args.split, args.scans)
    print("| split | instructions | ceiling SR | the same, room names unknown | goal determined | consistent goals, "
          "mean / median | first edge named by its turn | first edge alone in its sector |")
    print("|---|---|---|---|---|---|---|---|")
    print(f"| {args.split} | {out['instructions']} | {out['ceiling_sr']:.1f} | {out['ceiling_sr_room_names_unknown']:.1f} | "
          f"{out['determined']:.1f}% | "
          f"{out['consistent_goals_mean']:.2f} / {out['consistent_goals_median']:.0f} | {out['first_step_determined_by_turn']:.1f}% | "
          f"{out['first_edge_alone_in_its_sector']:.1f}% |")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
