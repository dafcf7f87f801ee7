"""Closed-loop evaluation of an agent on a split, or scoring of a results file.

Run agents (writes <agent>_trajectories.json, <agent>_metrics.json, <agent>_metrics.md and metrics.md):
    python scripts/evaluate.py --data DIR --dataset r2r --split val_unseen --agent random shortest --out OUT

Score any results file in the R2R results format, with no meshes at all (real R2R data too):
    python scripts/evaluate.py --dataset r2r --episodes R2R_val_unseen.json --connectivity CONN_DIR \
        --trajectories results.json --out OUT
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ver_sim import cli as arg
from ver_sim.episodes import load_bboxes, load_r2r, load_reverie, load_split
from ver_sim.evaluation import (RandomAgent, ShortestPathAgent, load_results, markdown_table, run_closed_loop,
                                score_results, write_outputs)
from ver_sim.graph import NavGraph
from ver_sim.io import atomic_write_text
from ver_sim.outputs import add_overwrite_flag, claim, command
from ver_sim.scene.errors import InputError, SceneFormatError
from ver_model.nav_setup import add_live_flags
from ver_model.train.checkpoint import CheckpointError
from ver_model.train.closed_loop import END_RULES, WEIGHTS


@command
def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default="r2r", choices=["r2r", "reverie", "r4r"])
    ap.add_argument("--out", required=True, help="folder for the trajectories, metrics JSON and markdown table")
    add_overwrite_flag(ap)
    ap.add_argument("--data", help="benchmark root (v1/scans, connectivity, R2R/...): closed-loop mode")
    ap.add_argument("--split", default="val_unseen")
    ap.add_argument("--agent", nargs="+", default=["random", "shortest"], choices=["random", "shortest", "ver"])
    ap.add_argument("--ckpt", help="the VER agent's checkpoint (scripts/train_nav.py), for --agent ver")
    ap.add_argument("--features", help="exported VER features, or 'oracle' (ground-truth occupancy), 'oracle_share' "
                                       "(its class shares) or 'oracle+rooms' (and room types), for --agent ver")
    ap.add_argument("--perception", help="live mode for --agent ver: a perception checkpoint (rgbd observations)")
    add_live_flags(ap)
    ap.add_argument("--vocab", help="a word vocabulary file; the VER agent uses its checkpoint's, and one that differs "
                                    "from it is an error (baselines: default DATA/R2R/vocab.txt)")
    ap.add_argument("--device", default="auto", help="the VER agent's device: auto, cpu or cuda[:i]")
    ap.add_argument("--batch", type=arg.positive_int, default=16,
                    help="VER agent: episodes run together (at most the episodes evaluated: a larger batch is that)")
    ap.add_argument("--amp", action="store_true", help="bf16 mixed precision on CUDA")
    ap.add_argument("--scans", help="comma-separated scans: only their episodes")
    ap.add_argument("--zero-visual", action="store_true", help="evaluate the VER agent with its features zeroed")
    ap.add_argument("--end-rule", choices=END_RULES, default="limit",
                    help="VER agent: where an episode ends goes to the visited node with the best recorded STOP "
                         "probability: duet, on STOP and at the step limit (DUET's rollout); limit, only at the step "
                         "limit (this project's rule before 2026-12-21)")
    ap.add_argument("--weights", choices=WEIGHTS, default="auto",
                    help="VER agent: the checkpoint's weight EMA (train_nav.py --ema) or its trained weights; auto: "
                         "the EMA where it has one")
    ap.add_argument("--name", help="row name for the VER agent (default: ver)")
    ap.add_argument("--trace", action="store_true",
                    help="VER agent: also write <name>_trace.json (per step p3d, memory graph, fused probabilities) for the viewer")
    ap.add_argument("--limit", type=arg.limit, help="the first N episodes only (default: all)")
    ap.add_argument("--seed", type=arg.seed, default=0)
    ap.add_argument("--trajectories", help="a results file to score (scoring mode)")
    ap.add_argument("--episodes", help="the episodes file the results were made for (scoring mode)")
    ap.add_argument("--connectivity", help="the connectivity folder (scoring mode)")
    ap.add_argument("--bboxes", help="REVERIE BBoxes.json or BBox folder (scoring mode, REVERIE)")
    ap.add_argument("--partial", action="store_true", help="scoring mode: score a results file that covers a subset "
                                                           "of the episodes (the table says how many)")
    args = ap.parse_args(argv)
    try:
        return _run(args)
    except (SceneFormatError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2)


def _run(args) -> dict:
    out = Path(args.out)
    claim(out, "evaluation", args.overwrite)
    if args.trajectories:
        if not (args.episodes and args.connectivity):
            raise InputError("scoring mode needs --episodes and --connectivity")
        eps = load_reverie(args.episodes) if args.dataset == "reverie" else load_r2r(args.episodes)
        graphs = {s: NavGraph.from_file(Path(args.connectivity) / f"{s}_connectivity.json", s) for s in {e.scan for e in eps}}
        bboxes = load_bboxes(args.bboxes) if args.bboxes else None
        results = load_results(args.trajectories)
        scores = score_results(results, eps, graphs, args.dataset, bboxes, source=args.trajectories, partial=args.partial,
                               episodes_source=args.episodes)
        name = Path(args.trajectories).stem
        write_outputs(out, name, results, scores, args.dataset)
        print(markdown_table({name: scores["summary"]}, args.dataset))
        return {name: scores}
    if not args.data:
        raise InputError("give --data (closed-loop mode) or --trajectories (scoring mode)")
    from ver_sim.env import VLNEnv
    from ver_sim.episodes.instructions import Vocab

    if "ver" in args.agent and not (args.ckpt and (args.features or args.perception)):
        raise InputError("--agent ver needs --ckpt (scripts/train_nav.py) and --features (exported VER features, or "
                         "'oracle') or --perception (live mode)")
    scans = args.scans.split(",") if args.scans else None
    if scans:
        from ver_model.nav_setup import check_scans

        check_scans(args.data, [args.dataset], args.split, scans)
    eps = load_split(args.data, args.dataset, args.split)
    if scans:
        eps = [e for e in eps if e.scan in scans]
    vocab, ver = args.vocab, None
    if "ver" in args.agent:
        ver = _ver_agent(args)
        vocab = Vocab(list(ver[1]))
    features = args.features
    from ver_model.nav_setup import ORACLES, oracle_features

    if features in ORACLES:
        features = oracle_features(args.data, sorted({e.scan for e in eps}), tuple(ver[0].cfg.volume_shape),
                                   kind=features)
    if ver is not None and features:        # the features the agent was trained on (their source and shape)
        from ver_model.nav_setup import check_ver_source, ver_source

        check_ver_source(args.ckpt, ver[2], ver[0].cfg, ver_source(features))
    mode = ("features" if features else "rgbd") if "ver" in args.agent else "graph"
    from ver_model.nav_setup import live_rig

    live = ver[0].__dict__.get("encoder") if ver is not None and not features else None   # live mode's perception
    env = VLNEnv(args.data, args.dataset, args.split, obs_mode=mode, features=features, vocab=vocab,
                 rig=live_rig(live, args.view_size), episodes=eps)
    bboxes = env.bboxes
    rows, all_scores = {}, {}
    for name in args.agent:
        traces = None
        if name == "ver":
            from ver_model.train.closed_loop import ClosedLoopVER
            from ver_sim.vector_env import VectorVLNEnv

            name = args.name or ("ver_zero_visual" if args.zero_visual else "ver")
            batch = min(args.batch, len(eps) if args.limit is None else min(args.limit, len(eps)))  # no idle slots
            runner = ClosedLoopVER(ver[0], VectorVLNEnv(env, batch, pair_walks=ver[0].cfg.graph_attention),
                                   trace=args.trace, amp=args.amp, end=args.end_rule)
            results = runner.run(args.limit, desc=f"{name} on {args.split}")
            traces = runner.traces
        else:
            agent = RandomAgent(args.seed) if name == "random" else ShortestPathAgent(env)
            results = run_closed_loop(env, agent, args.limit, desc=f"{name} on {args.split}")
        scores = score_results(results, eps, env._graphs, args.dataset, bboxes, partial=args.limit is not None)
        write_outputs(out, name, results, scores, args.dataset)
        if traces is not None:
            from ver_sim.io import atomic_write_json

            atomic_write_json(out / f"{name}_trace.json", traces)
        rows[name] = scores["summary"]
        all_scores[name] = scores
    table = markdown_table(rows, args.dataset)
    atomic_write_text(out / "metrics.md", table)
    print(table)
    return all_scores


def _ver_agent(args):
    """(agent on its device, the checkpoint's vocabulary words, the checkpoint); a --vocab that differs is an error."""
    from ver_model.train.closed_loop import load_agent
    from ver_model.train.navigation import resolve_device

    agent, words, ck = load_agent(args.ckpt, resolve_device(args.device), args.zero_visual, args.weights)
    print(f"[evaluate] {args.ckpt}: the {'weight EMA' if ck['weights'] == 'ema' else 'trained weights'}")
    if words is None:
        raise SceneFormatError(args.ckpt, "config.vocab", "the checkpoint carries no word vocabulary",
                               "train it again with this version of scripts/train_nav.py")
    if args.vocab:
        from ver_sim.episodes.instructions import Vocab

        given = Vocab.load(args.vocab).words
        if given != list(words):
            raise SceneFormatError(args.vocab, "vocabulary", f"{len(given)} words that differ from the "
                                   f"{len(words)} the checkpoint was trained with",
                                   "leave out --vocab (the checkpoint's is used) or evaluate a checkpoint trained with it")
    if args.perception:
        from ver_model.nav_setup import check_level
        from ver_model.perception import load_perception

        perception = load_perception(args.perception)
        if not args.features:               # live mode: the perception checkpoint it was trained with
            from ver_model.nav_setup import check_ver_source, ver_source

            check_ver_source(args.ckpt, ck, agent.cfg, ver_source(None, perception, args.perception, args.level,
                                                                   args.view_size))
        check_level(perception, args.level, args.perception)
        agent.attach_encoder(perception, args.level)
    return agent, words, ck


def cli() -> None:
    """The console command `ver-evaluate`: main() with input errors as one line and exit code 2."""
    from ver_sim.cli import run

    run(main)


if __name__ == "__main__":
    cli()
