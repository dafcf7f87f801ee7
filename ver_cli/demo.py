"""The main job on the embedded default (procedural houses), end to end.

    python scripts/demo.py --out out/demo          (make demo; about 15 minutes on 2 CPU cores)

1. a small procedural benchmark: houses in the Matterport3D layout with R2R, REVERIE and R4R episodes;
2. pictures: the 36-view panorama (RGB and depth) at one viewpoint, a top-down map with reference
   paths, occupancy slices;
3. the train and val_unseen datasets rendered to HDF5 (36 views at 96x96, every label);
4. the tiny perception model trained for a few minutes, evaluated on val_unseen, its VER exported;
5. the navigation agent trained for a fixed number of updates (160 by default: SAP on R2R, batches of 16; an
   R2R agent trains on R2R, as the paper's does; the table is R2R's), once on the learned VER and once on the
   oracle VER (ground-truth occupancy: the upper bound of perfect perception), the two side by side, one thread
   each, so that the table is the same on every machine;
6. closed-loop evaluation on val_unseen: both VER agents, the learned one with its features zeroed,
   next to the random and shortest-path agents, and the model zoo's agents (zoo/: trained for an hour by the
   recipes of docs/results/navigation.md, on houses that do not include the demo's, which is checked; an agent that
   reads a learned VER reads its zoo perception model's VER of the demo's val_unseen views, exported here);
7. a top-down PNG of a few episodes (reference green, agent red, graph) and a standalone HTML scene
   of the viewer with those episodes.
Every step keeps its output; re-running reuses what is already done. The demo's own agents are minutes old:
they show the pipeline working, not results (docs/results/ has the measured ones, and the zoo rows show what the
recipes reach).
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

from ver_cli import eval_perception, evaluate, make_benchmark, render_dataset, train_perception
from ver_sim import cli as arg
from ver_sim.labels import LabelMaker
from ver_sim.outputs import add_overwrite_flag, claim, command
from ver_sim.render import CameraRig, Renderer, panorama
from ver_sim.scene.scan import Scan
from ver_sim.scene.textured import find_textured_mesh
from ver_sim.viz import occupancy_slices, topdown_map

STEPS = 8
EVALUATIONS = {"ver": ("ver", "ver_zero_visual"), "ver_oracle": ("ver_oracle",)}   # agent -> its scored rows


def stage(i: int, text: str) -> None:
    print(f"[demo] {i}/{STEPS} {text}", flush=True)


def stale_perception(ck: Path) -> str | None:
    """Why the demo's perception checkpoint `ck` cannot be resumed with today's tiny config (None if it can,
    or if there is none): a checkpoint of an older model config would stop the demo with an error."""
    from ver_model.config import load_config
    from ver_model.train import checkpoint

    if not ck.exists():
        return None
    try:
        checkpoint.load(ck, "perception", load_config("tiny").to_dict()["model"])
    except checkpoint.CheckpointError as e:
        return str(e).split(";")[0]
    return None


def nav_budget(ck: Path) -> tuple[int, float] | None:
    """(SAP updates, minutes) a navigation checkpoint was trained with, or None if there is none."""
    from ver_model.train import checkpoint

    if not ck.exists():
        return None
    a = checkpoint.load(ck, "navigation")["config"]["args"]
    return a["pretrain_steps"], float(a["time_limit"] or 0)


def train_side_by_side(runs: dict, bench: Path, args) -> None:
    """Train the navigation agents of `runs` ({name: (folder, features)}) at once, one process and one torch
    thread each, for `--pretrain-steps` updates (and at most `--nav-minutes`, when given): on 2 cores two
    single-threaded runs finish sooner than the same runs one after the other on two threads
    (docs/notebook/RESULTS.md, "`make demo` with its agents side by side"). Each run's output goes to its folder's
    train_log.txt; a failed run stops the demo with its log's end."""
    procs = {}
    for name, (ndir, feats) in runs.items():
        ndir.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "ver_cli.train_nav", "--data", str(bench),
               "--features", feats, "--out", str(ndir), "--dataset", "r2r", "--tasks", "sap",
               "--pretrain-steps", str(args.pretrain_steps), "--time-limit", str(args.nav_minutes),
               "--steps", str(args.dagger_steps), "--device", args.device, "--threads", "1"]
        log = ndir / "train_log.txt"
        with open(log, "w") as f:                   # the child writes through its own copy of the descriptor
            procs[name] = (subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT), log)
        budget = f"{args.pretrain_steps} updates" + (f", at most {args.nav_minutes:g} minutes" if args.nav_minutes else "")
        print(f"  {name}: {budget}, log in {log}", flush=True)
    failed = []
    try:
        for name, (proc, log) in procs.items():
            rc = proc.wait()
            tail = log.read_text().splitlines()[-12:]
            if rc != 0:
                failed.append(f"{name} (exit {rc}):\n" + "\n".join(tail))
            else:
                done = [line for line in tail if "reached at step" in line][-1:]
                print(f"  {name} done" + (f": {done[0].split('[train_nav]')[-1].strip()}" if done else ""), flush=True)
    finally:                       # interrupted (Ctrl-C): no training left running behind the demo
        for proc, _ in procs.values():
            if proc.poll() is None:
                proc.terminate()
    if failed:
        raise SystemExit("demo.py: navigation training failed: " + "\n".join(failed))


def zoo_features(card: dict, folder: Path, bench: Path, splits: dict, views: Path | None, work: Path,
                 device: str = "auto") -> str | None:
    """The VER that the zoo's learned-VER navigation entry `card` reads on the demo's val_unseen houses: its
    perception entry's export of the demo's rendered views `views`, made once into `work`/<perception entry>. None
    (and why, printed) where it cannot be made: that model trained on one of the houses, or the views are of
    another rig than the one it trained on."""
    from ver_model import zoo
    from ver_model.perception import load_perception
    from ver_model.provenance import check_rig
    from ver_model.train.checkpoint import CheckpointError
    from ver_sim.dataset import open_h5, recorded_rig

    p = zoo.perception_of(card, folder)
    _, seen = zoo.unseen(p, bench, splits["val_unseen"])
    if seen:
        print(f"  zoo/{card['name']}: its perception model zoo/{p['name']} trained on the demo's val_unseen houses "
              f"{', '.join(seen)}: not scored")
        return None
    files = sorted(Path(views).glob("*.h5")) if views else []
    if not files:
        print(f"  zoo/{card['name']}: reads the VER of zoo/{p['name']}, and no rendered val_unseen views were given: "
              "not scored")
        return None
    with open_h5(files[0]) as f:
        rig = recorded_rig(f)
    try:
        check_rig(p["checkpoint"], load_perception(p["checkpoint"]), rig, f"the demo's views ({views})",
                  "run the demo with the --size it trained at")
    except CheckpointError as e:
        print(f"  zoo/{card['name']}: {e}: not scored")
        return None
    out = work / p["name"] / "val_unseen"
    if not (out / "export.json").exists():
        print(f"  zoo/{card['name']}: the VER of the demo's val_unseen views by zoo/{p['name']}")
        eval_perception.main(["--ckpt", p["checkpoint"], "--data", str(views), "--out", str(out), "--export-features",
                              "--device", device])
    return str(out)


def score_zoo(args, bench: Path, splits: dict, common: list[str], ev: Path, views: Path | None = None,
              work: Path | None = None) -> list[str]:
    """The zoo's agents on the demo's val_unseen houses, each checked to have trained on none of them: a table row
    each (named zoo_<entry>). An entry that reads a learned VER reads its perception entry's export of the demo's
    rendered val_unseen views `views` (made into `work`), where that model is new to the houses too and trained on
    views of the same rig."""
    from ver_model import zoo

    folder = zoo.repo_zoo() if args.zoo is None else (None if args.zoo == "none" else Path(args.zoo))
    rows = []
    for card in zoo.entries(folder):
        name = f"zoo_{card['name']}"
        if card["kind"] != "navigation":
            print(f"  zoo/{card['name']}: a {card['kind']} model, not an agent: not scored here")
            continue
        if card["features"] not in ("oracle", "learned"):
            print(f"  zoo/{card['name']}: reads features {card['features']!r}, which the demo does not make: skipped")
            continue
        new, seen = zoo.unseen(card, bench, splits["val_unseen"])
        if seen:
            print(f"  zoo/{card['name']}: trained on the demo's val_unseen houses {', '.join(seen)}: not scored")
            continue
        if (ev / f"{name}_metrics.md").exists():
            rows.append((ev / f"{name}_metrics.md").read_text().splitlines()[-1])
            continue
        feats = "oracle"
        if card["features"] == "learned":
            feats = zoo_features(card, folder, bench, splits, views, work or ev / "zoo_features",
                                 getattr(args, "device", "auto"))
            if feats is None:
                continue
        print(f"  zoo/{card['name']}: {card['command']} ({card['commit']}); none of the demo's {len(new)} "
              f"val_unseen houses among its {len(card['train_scans'])} training houses")
        evaluate.main(common + ["--agent", "ver", "--name", name, "--ckpt", card["checkpoint"], "--features", feats])
        rows.append((ev / f"{name}_metrics.md").read_text().splitlines()[-1])
    return rows


@command
def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/demo")
    add_overwrite_flag(ap)
    ap.add_argument("--seed", type=arg.seed, default=0)
    ap.add_argument("--train-houses", type=arg.positive_int, default=8, help="procedural training houses")
    ap.add_argument("--paths-per-house", type=arg.positive_int, default=48,
                    help="R2R paths per training house (val_unseen and test: half); more paths cost no rendering")
    ap.add_argument("--size", type=arg.image_size, default=96, help="view width and height of the datasets (pixels)")
    ap.add_argument("--perception-steps", type=arg.positive_int, default=300)
    ap.add_argument("--nav-minutes", type=arg.non_negative_float, default=0.0,
                    help="a time limit on each navigation agent's training (0, the default: none, so the "
                         "updates alone decide and the table is the same on every machine)")
    ap.add_argument("--pretrain-steps", type=arg.non_negative_int, default=160,
                    help="SAP mini-batches of each navigation agent (0: none)")
    ap.add_argument("--zoo", default=None,
                    help="model zoo folder whose agents are scored beside the demo's (default: the checkout's zoo/; "
                         "'none': skip)")
    ap.add_argument("--dagger-steps", type=arg.non_negative_int, default=0, help="DAgger mini-batches (0: none)")
    ap.add_argument("--device", default="auto")
    args = ap.parse_args(argv)
    out = Path(args.out)
    claim(out, "demo", args.overwrite)
    bench = out / "benchmark"
    t0 = time.time()

    if not (bench / "splits.json").exists():
        stage(1, "generating the procedural benchmark")
        make_benchmark.main(["--out", str(bench), "--seed", str(args.seed), "--train-houses", str(args.train_houses),
                             "--val-unseen-houses", "2", "--test-houses", "1",
                             "--paths-per-house", str(args.paths_per_house)])
    else:
        stage(1, f"benchmark already in {bench}")
    splits = json.loads((bench / "splits.json").read_text())
    scan = Scan.load(bench, splits["val_unseen"][0])
    labels = LabelMaker(scan, cache_dir=bench / "cache")

    stage(2, "panorama, top-down map and labels")
    if not (out / "occupancy_slices.png").exists():
        vid = max(scan.graph.viewpoints, key=lambda v: scan.graph.graph.degree[v])
        rig = CameraRig(width=224, height=224)
        renderer = Renderer(scan, rig)
        views = renderer.render(vid)
        renderer.close()
        Image.fromarray(panorama(views["rgb"], rig)).save(out / "panorama.png")
        if find_textured_mesh(bench, scan.id) is not None:       # the same views of the textured mesh
            textured = Renderer(scan, rig, mesh="textured")
            Image.fromarray(panorama(textured.render(vid)["rgb"], rig)).save(out / "panorama_textured.png")
            textured.close()
        else:
            print(f"  {scan.id} has no matterport_mesh/ (a benchmark made before textured meshes): no textured panorama")
        depth = (np.clip(views["depth"] / 8.0, 0, 1) * 255).astype(np.uint8)[..., None].repeat(3, -1)
        Image.fromarray(panorama(depth, rig)).save(out / "panorama_depth.png")
        eps = json.loads((bench / "R2R" / "R2R_val_unseen.json").read_text())
        colours = [(220, 30, 30), (30, 120, 220), (30, 170, 60)]
        paths = [(e["path"], colours[k % 3]) for k, e in enumerate([e for e in eps if e["scan"] == scan.id][:3])]
        topdown_map(scan, labels.grid, paths=paths).save(out / "topdown.png")
        occupancy_slices(labels.viewpoint(vid).occupancy["32x120x120"]).save(out / "occupancy_slices.png")

    stage(3, "rendering the train and val_unseen datasets (36 views, every label)")
    for split in ("train", "val_unseen"):
        render_dataset.main(["--data", str(bench), "--split", split, "--out", str(out / "dataset" / split),
                             "--width", str(args.size), "--height", str(args.size), "--workers", "2",
                             "--overwrite"])      # the demo owns its folder: files of an older format are remade

    stage(4, "training the tiny perception model, evaluating it, exporting its VER")
    pdir = out / "runs" / "perception"
    stale = stale_perception(pdir / "checkpoint.pt")
    if stale:      # a model of an older version of the config: what was made from it goes with it
        print(f"  {stale}: training it again (its evaluation, VER export, learned-VER agent and evaluations are remade)")
        for d in (pdir, out / "features", out / "runs" / "navigation", out / "eval"):
            shutil.rmtree(d, ignore_errors=True)
    train_perception.main(["--config", "tiny", "--data", str(out / "dataset" / "train"), "--out", str(pdir),
                           f"train.steps={args.perception_steps}", "train.log_every=20", "train.ckpt_every=100"])
    ck = pdir / "checkpoint.pt"
    if not (pdir / "eval_val_unseen" / "perception_metrics.md").exists():
        eval_perception.main(["--ckpt", str(ck), "--data", str(out / "dataset" / "val_unseen"),
                              "--out", str(pdir / "eval_val_unseen"), "--name", "tiny (demo)"])
    for split in ("train", "val_unseen"):
        if not (out / "features" / split).is_dir():
            eval_perception.main(["--ckpt", str(ck), "--data", str(out / "dataset" / split),
                                  "--out", str(out / "features" / split), "--export-features"])

    stage(5, "training the navigation agent on the learned VER and on the oracle VER (SAP on R2R), side by side")
    runs = {"ver": (out / "runs" / "navigation", str(out / "features" / "train")),
            "ver_oracle": (out / "runs" / "navigation_oracle", "oracle")}
    todo = {name: run for name, run in runs.items() if not (run[0] / "checkpoint.pt").exists() or args.dagger_steps}
    for name, (ndir, _) in runs.items():
        old = nav_budget(ndir / "checkpoint.pt")
        if name not in todo and old != (args.pretrain_steps, args.nav_minutes):
            print(f"  {name}: the checkpoint in {ndir} was trained for {old[0]} updates and {old[1]:g} minutes, not "
                  f"{args.pretrain_steps} and {args.nav_minutes:g}: training it again (its evaluations are remade)")
            todo[name] = runs[name]
            for scored in EVALUATIONS[name]:            # the evaluations of that checkpoint are made again
                for suffix in ("metrics.md", "metrics.json"):
                    (out / "eval" / f"{scored}_{suffix}").unlink(missing_ok=True)
    train_side_by_side(todo, bench, args)

    stage(6, "closed-loop evaluation on val_unseen")
    ev = out / "eval"
    common = ["--data", str(bench), "--dataset", "r2r", "--split", "val_unseen", "--device", args.device, "--out", str(ev)]
    learned = ["--ckpt", str(runs["ver"][0] / "checkpoint.pt"), "--features", str(out / "features" / "val_unseen")]
    scored = {"random": ["--agent", "random", "shortest"],
              "ver": ["--agent", "ver", "--trace"] + learned,
              "ver_zero_visual": ["--agent", "ver", "--zero-visual"] + learned,
              "ver_oracle": ["--agent", "ver", "--name", "ver_oracle", "--features", "oracle",
                             "--ckpt", str(runs["ver_oracle"][0] / "checkpoint.pt")]}
    for name, flags in scored.items():
        if not (ev / f"{name}_metrics.md").exists():
            evaluate.main(common + flags)
    rows = (ev / "random_metrics.md").read_text().splitlines()
    rows += [(ev / f"{name}_metrics.md").read_text().splitlines()[-1] for name in ("shortest", *list(scored)[1:])]
    zoo_rows = score_zoo(args, bench, splits, common, ev, views=out / "dataset" / "val_unseen",
                         work=out / "zoo_features")
    from ver_sim.io import atomic_write_text

    atomic_write_text(ev / "table.md", "\n".join(rows + zoo_rows) + "\n")

    stage(7, "a top-down map of episodes")
    res = {r["instr_id"]: [t[0] for t in r["trajectory"]] for r in json.loads((ev / "ver_trajectories.json").read_text())}
    eps = [e for e in json.loads((bench / "R2R" / "R2R_val_unseen.json").read_text()) if e["scan"] == scan.id]
    paths = []
    for e in eps[:3]:
        iid = f"{e['path_id']}_0"
        paths += [(res.get(iid, e["path"][:1]), (220, 30, 30)), (e["path"], (30, 170, 60))]   # the reference on top
    topdown_map(scan, labels.grid, paths=paths).save(out / "episodes_topdown.png")

    stage(8, "a standalone HTML scene of the viewer")
    from ver_cli import viewer

    viewer.main(["--data", str(bench), "--scan", scan.id, "--views", str(out / "dataset" / "val_unseen"),
                 "--episodes", str(ev / "ver_trajectories.json"), "--port", "0", "--export-html", str(out / "scene.html")])

    print((pdir / "eval_val_unseen" / "perception_metrics.md").read_text())
    print((ev / "table.md").read_text())
    print(f"The demo's agents trained for {args.pretrain_steps} updates on {len(splits['train'])} houses: they show the "
          "pipeline working and are not results (a few points of SR is one or two instructions here, and the "
          "learned, zeroed and oracle rows of such young agents are not ordered reliably). The zoo rows are agents "
          "trained by the recipes of docs/results/navigation.md; the figures are on those pages.")
    print(f"[demo] done in {time.time() - t0:.0f} s. Everything is in {out}: metrics {ev}/table.md, "
          f"pictures panorama.png topdown.png occupancy_slices.png episodes_topdown.png, viewer page scene.html, "
          f"models runs/perception and runs/navigation, datasets dataset/, features features/", flush=True)


def cli() -> None:
    """The console command `ver-demo`: main() with input errors as one line and exit code 2."""
    from ver_sim.cli import run

    run(main)


if __name__ == "__main__":
    cli()
