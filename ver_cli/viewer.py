"""The interactive viewer: a scan with its graph, views, labels, predictions and episodes, in the browser.

    python scripts/viewer.py --data DIR --scan SCAN [--views RENDERED] [--ckpt PERCEPTION_CKPT]
        [--episodes OUT/ver_trajectories.json] [--dataset r2r --split val_unseen] [--port 8080]
    python scripts/viewer.py --data DIR --scan SCAN ... --export-html scene.html   (a standalone page, no server)

Serves on 127.0.0.1 (open http://127.0.0.1:PORT); `--host 0.0.0.0` opens it to the network, with a
warning. --views: a folder of rendered <scan>.h5 (scripts/render_dataset.py), else the views are
rendered live with SAPIEN. --episodes: an evaluate.py trajectories file; run evaluate.py with --trace
for the volume-state heatmap, memory graph and fused probabilities at each step.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ver_sim import cli as arg
from ver_sim.io import atomic_write_text
from ver_sim.outputs import add_overwrite_flag, check_file, command
from ver_sim.viewer import SceneViewer, load_trajectories, warn_if_public
from ver_sim.scene.errors import InputError


@command
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="benchmark or Matterport3D root (v1/scans, connectivity)")
    ap.add_argument("--scan", help="scan id (default: the first in connectivity/scans.txt)")
    ap.add_argument("--views", help="folder of rendered <scan>.h5 files")
    ap.add_argument("--ckpt", help="a perception checkpoint: predictions beside the ground truth (needs --views)")
    ap.add_argument("--episodes", help="an evaluate.py <agent>_trajectories.json")
    ap.add_argument("--dataset", default="r2r", choices=["r2r", "reverie", "r4r"])
    ap.add_argument("--split", default="val_unseen")
    ap.add_argument("--viewpoint", help="the viewpoint selected first (default: the first episode's start)")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=arg.port, default=8080, help="0: any free port")
    ap.add_argument("--export-html", help="write a standalone HTML page of the scene and exit")
    add_overwrite_flag(ap, "--export-html")
    args = ap.parse_args(argv)
    if args.export_html:
        check_file(args.export_html, "viewer page", args.overwrite)
    import viser

    data = Path(args.data)
    scan = args.scan
    if scan is None:
        listing = data / "connectivity" / "scans.txt"
        if not listing.exists():
            raise InputError(f"{listing}: missing; name the scan with --scan")
        scan = listing.read_text().split()[0]
    if not (data / "v1" / "scans" / scan).is_dir():
        raise InputError(f"{data / 'v1' / 'scans' / scan}: no such scan (see {data / 'connectivity' / 'scans.txt'})")
    if args.episodes:
        load_trajectories(args.episodes)       # a malformed file ends here, before the server starts
    warn_if_public(args.host)
    server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
    predictor = None
    if args.ckpt:
        from ver_model.overlay import PerceptionOverlay

        predictor = PerceptionOverlay.load(args.ckpt, Path(args.views) / f"{scan}.h5" if args.views else None)
    viewer = SceneViewer(server, data, scan, views=args.views, predictor=predictor, episodes=args.episodes,
                         dataset=args.dataset, split=args.split)
    first = args.viewpoint or (viewer.episodes[0]["reference"][0] if viewer.episodes else sorted(viewer.positions)[0])
    viewer.select(first)
    if args.export_html:
        html = server.get_scene_serializer().as_html()
        atomic_write_text(args.export_html, html)
        print(f"[viewer] wrote {args.export_html} ({len(html) / 1e6:.1f} MB)")
        server.stop()
        viewer.close()
        return
    print(f"[viewer] serving scan {scan} on http://{args.host}:{server.get_port()} (Ctrl+C to stop)", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
        viewer.close()


def cli() -> int:
    """The console command `ver-viewer`: main() with input errors as one line and exit code 2."""
    from ver_sim.cli import run

    return run(main)


if __name__ == "__main__":
    sys.exit(cli())
