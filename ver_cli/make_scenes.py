"""Write N procedural houses in the real Matterport3D layout.

    python scripts/make_scenes.py --out DIR --houses N --seed S [--shape mp3d]

writes DIR/v1/scans/<scan>/house_segmentations/<scan>.house and .ply,
DIR/connectivity/<scan>_connectivity.json and DIR/connectivity/scans.txt.
The same seed gives byte-identical files; a house already written is written again identically.
"""
from __future__ import annotations

import argparse
import time

from ver_sim import cli as arg
from ver_sim.outputs import add_overwrite_flag, claim, command
from ver_sim.progress import progress
from ver_sim.scene.procedural import update_scans_txt, write_house_files
from ver_sim.scene.shapes import SHAPES, generate


@command
def main(argv=None) -> list[str]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="root folder (gets v1/scans/ and connectivity/)")
    ap.add_argument("--houses", type=arg.positive_int, default=5)
    ap.add_argument("--seed", type=arg.seed, default=0)
    ap.add_argument("--first", type=arg.non_negative_int, default=0,
                    help="index of the first house (houses are numbered per seed from 0)")
    ap.add_argument("--shape", choices=SHAPES, default="small",
                    help="small: one floor of 3-8 rooms, 20-60 viewpoints (the benchmarks' houses); mp3d: one to "
                         "three storeys joined by stairs, 8-40 rooms, about a hundred viewpoints (ver_sim/scene/storeys.py)")
    ap.add_argument("--mesh-edge", type=arg.float_range(0.01, 1.0, hint="a scan's density is 0.02-0.05"), default=None, metavar="M",
                    help="cut every surface into cells about M metres long, with 2 mm of noise, for a scan's face "
                         "count (a one-floor house: 0.1 about 0.26 M faces, 0.05 about 1 M); default: the parts' own triangles")
    add_overwrite_flag(ap)
    args = ap.parse_args(argv)
    claim(args.out, "scenes", args.overwrite)
    t0 = time.time()
    scans = []
    for i in progress(range(args.first, args.first + args.houses), desc="houses", unit="house"):
        h = generate(args.seed, i, args.shape)
        write_house_files(h, args.out, edge=args.mesh_edge)
        scans.append(h.scan)
    update_scans_txt(args.out, scans)
    print(f"wrote {len(scans)} houses to {args.out} in {time.time() - t0:.1f} s: {' '.join(scans)}")
    return scans


def cli() -> None:
    """The console command `ver-make-scenes`: main() with input errors as one line and exit code 2."""
    from ver_sim.cli import run

    run(main)


if __name__ == "__main__":
    cli()
