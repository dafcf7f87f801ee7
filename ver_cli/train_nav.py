"""Train the VER navigation agent: offline pretraining, then DAgger in closed loop, on batches of episodes.

    python scripts/train_nav.py --data BENCH --features FEATURES --out runs/nav [--dataset r2r reverie]
        [--pretrain-steps 300] [--tasks mlm sap og] [--steps 200] [--batch 16] [--device auto|cpu|cuda] [--amp]
        [--no-volume-state] [--no-episodic-memory] [--neighbourhood 9] [--zero-visual] [--preset small|paper]
    torchrun --nproc_per_node 2 scripts/train_nav.py ...   (gloo on CPU, nccl on GPUs; gradients averaged over ranks)

FEATURES: a folder of <scan>.h5 from `scripts/eval_perception.py --export-features` covering the split's
scans, or `oracle`: the ground-truth occupancy of every viewpoint as one-hot classes (ver_sim.oracle,
written once to BENCH/cache/oracle_<shape>/), the upper bound of perfect perception. Live mode:
`--perception CKPT` instead renders rgbd views (`--view-size`) and computes the VER with the frozen
perception model at every step (slower; the same modules). `--init CKPT` starts from another navigation
checkpoint's weights (an R2R agent fine-tuned on R4R, say): the same agent flags, vocabulary and features;
the text positions grow where the new instructions are longer. Pretraining (§3.5: MLM, SAP, and OG on
REVERIE, one task per mini-batch at equal ratios) writes OUT/pretrain/; DAgger starts from it and writes
OUT/. Both resume from their checkpoints. The checkpoint carries the agent config, the word vocabulary
and the feature standardisation, so `evaluate.py` needs nothing else. `--ema DECAY` also keeps an exponential
moving average of the weights (not in the paper); the checkpoint carries it beside the trained weights, and
`evaluate.py` (and `--init`) read it unless given `--weights raw`.

Presets: `small` (default) is the recipe measured on this machine (docs/notebook/RESULTS.md);
`paper` sets the paper's values (§3.5: D = 768, 4-layer MLTs, pretraining batch 64 at lr 1e-4, DAgger
batch 8 at lr 1e-5, Eq. (9) as written, sigma 3 and an unweighted focal term, raw features). Any flag
given on the command line overrides its preset.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

import torch

from ver_model.agent import VERAgent
from ver_model.nav_setup import (ORACLES, add_agent_flags, agent_config, apply_preset, check_level, check_scans,
                                 init_weights, live_rig, oracle_features, set_feature_norm, split_scans, ver_source)
from ver_model.train import checkpoint
from ver_model.train.device import end_distributed_run
from ver_model.train.navigation import LossConfig, OptimConfig, resolve_device, train_nav
from ver_sim import cli as arg
from ver_sim.dataset import DatasetError
from ver_sim.env import VLNEnv
from ver_sim.outputs import add_overwrite_flag, claim, command
from ver_sim.scene.errors import InputError, SceneFormatError
from ver_sim.vector_env import TEACHERS, VectorVLNEnv


def _rank() -> int:
    return torch.distributed.get_rank() if torch.distributed.is_initialized() else 0


@command
def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--features", help="exported VER features, or 'oracle' (ground-truth occupancy, one-hot), "
                                       "'oracle_share' (the class shares of every cell), 'oracle+rooms' (and room "
                                       "types; a diagnostic), or give --perception (live mode)")
    ap.add_argument("--out", required=True)
    add_overwrite_flag(ap)
    ap.add_argument("--dataset", nargs="+", default=["r2r"], choices=["r2r", "reverie", "r4r"])
    ap.add_argument("--split", default="train")
    ap.add_argument("--pretrain-steps", type=arg.non_negative_int, default=0, help="offline pretraining mini-batches (0: none)")
    ap.add_argument("--tasks", nargs="+", choices=["mlm", "sap", "og"], help="pretraining tasks (small: sap og; paper: mlm sap og)")
    ap.add_argument("--pretrain-lr", type=arg.positive_float)
    ap.add_argument("--pretrain-batch", type=arg.positive_int)
    ap.add_argument("--steps", type=arg.non_negative_int, default=200, help="DAgger mini-batches (0: none)")
    ap.add_argument("--batch", type=arg.positive_int, help="DAgger episodes per mini-batch")
    ap.add_argument("--lr", type=arg.positive_float)
    ap.add_argument("--warmup", type=arg.non_negative_int, help="linear learning-rate warm-up steps (each stage; 0: none)")
    ap.add_argument("--schedule", choices=["constant", "cosine"])
    ap.add_argument("--ema", type=arg.float_range(0, 1, hi_open=True, hint="0: off"), default=0.0,
                    help="also keep an exponential moving average of the weights with this decay (e.g. 0.999; "
                         "0: off; not in the paper); the checkpoint carries both, evaluate.py reads the EMA unless "
                         "given --weights raw")
    ap.add_argument("--focal-weight", type=arg.non_negative_float, help="weight of the volume-state heatmap focal term")
    ap.add_argument("--sigma", type=arg.positive_float, help="heatmap sigma in cells (paper: 3)")
    ap.add_argument("--tf-weight", type=arg.non_negative_float, default=0.25,
                    help="DAgger: weight of the teacher-forced term against the student's (paper: 0.25)")
    ap.add_argument("--student", choices=["sample", "argmax"], default="sample",
                    help="DAgger: the student's rollout samples its actions (paper, DUET) or takes the argmax")
    ap.add_argument("--feature-norm", choices=["cell", "cell_std", "none"],
                    help="cell: subtract the training mean of every (channel, cell), divide by each channel's std; "
                         "cell_std: divide by every (channel, cell)'s own std (before 2026-12-16); none: raw")
    ap.add_argument("--time-limit", type=arg.non_negative_float,
                    help="minutes per stage (stops early, checkpoint kept; 0 or left out: none)")
    ap.add_argument("--teacher", choices=TEACHERS,
                    help="the expert (default: path under --fusion revisit, else first_visits): first_visits (the "
                         "reference's viewpoints in the order of their first "
                         "visits, so where an R4R reference goes back no visited node is named; on R2R's and REVERIE's "
                         "references followed one viewpoint per action, the path teacher), path (the reference path "
                         "while the walk follows it, then the goal; DUET's R4R teacher; the default before 2026-12-21) "
                         "or goal (the shortest way to the goal from anywhere; before 2026-12-17)")
    ap.add_argument("--seed", type=arg.seed, default=0)
    ap.add_argument("--threads", type=arg.non_negative_int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--check-sync", action="store_true", help="under torchrun: compare the ranks' weights every step")
    ap.add_argument("--init", help="a navigation checkpoint whose weights the agent starts from (a fresh optimiser "
                                   "and schedule; the same agent flags, vocabulary and features)")
    add_agent_flags(ap)
    args = ap.parse_args(argv)
    apply_preset(args)
    if args.teacher is None:      # where visited nodes are targets the reference itself is the label
        args.teacher = "path" if args.fusion == "revisit" else "first_visits"
    try:
        res = _run(args)
    except (SceneFormatError, DatasetError, checkpoint.CheckpointError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2)
    end_distributed_run()
    return res


def _run(args) -> dict:
    if args.threads:
        torch.set_num_threads(args.threads)
    if not (args.features or args.perception):
        raise InputError("give --features (exported VER, or 'oracle') or --perception (live mode)")
    if args.scans:
        check_scans(args.data, args.dataset, args.split, args.scans.split(","))
    device = resolve_device(args.device)
    perception = None
    if args.perception:
        from ver_model.perception import load_perception

        perception = load_perception(args.perception)
        check_level(perception, args.level, args.perception)
    scans = args.scans.split(",") if args.scans else None
    features = args.features
    if features in ORACLES:
        features = oracle_features(args.data, split_scans(args.data, args.dataset, args.split, scans), kind=features)
    mode = "features" if features else "rgbd"
    source = ver_source(features or None, perception, args.perception, args.level, args.view_size)
    from ver_sim.episodes import load_split

    rig = live_rig(perception, args.view_size)
    envs = {}
    for d in args.dataset:
        eps = load_split(args.data, d, args.split)
        if scans:
            eps = [e for e in eps if e.scan in scans]
        envs[d] = VLNEnv(args.data, d, args.split, obs_mode=mode, features=features, vocab=args.vocab, rig=rig,
                         episodes=eps)
    first = envs[args.dataset[0]]
    cfg = agent_config(first, args, perception, max(e.max_tokens for e in envs.values()), source)
    init = checkpoint.load(args.init, "navigation") if args.init else None
    if init is not None:     # keep every position the checkpoint learned
        cfg.max_text_len = max(cfg.max_text_len, int(init["config"].get("agent", {}).get("max_text_len", 0)))
    print(f"[train_nav] agent config: {json.dumps(dataclasses.asdict(cfg))} ({mode} mode, {device})")
    torch.manual_seed(args.seed)
    agent = VERAgent(cfg).to(device)
    if perception is not None:
        agent.attach_encoder(perception, args.level)
    if mode == "features":
        set_feature_norm(agent, first, sorted({e.scan for env in envs.values() for e in env.episodes}), args.feature_norm)
    if init is not None:     # after the feature norm: the weights were trained with the checkpoint's own
        init_weights(agent, init, args.init, list(first.vocab.words), str(args.features), source)
    out = Path(args.out)
    # one run per folder: under torchrun rank 0 holds the lock, the other ranks check the folder's kind
    resume = not claim(out, "navigation run", args.overwrite, lock=True, writer=os.environ.get("RANK", "0") == "0").replaced
    meta = {"agent": dataclasses.asdict(cfg), "args": vars(args), "vocab": list(first.vocab.words),
            "features": str(args.features), "feature_source": source}
    loss = LossConfig(focal_weight=args.focal_weight, sigma=args.sigma, tf_weight=args.tf_weight, student=args.student)
    res = {}
    exclude_visited = cfg.fusion != "revisit"    # the goal-directed expert may name a visited node where it is legal
    if args.pretrain_steps:
        venvs = {d: VectorVLNEnv(e, args.pretrain_batch, pair_walks=cfg.graph_attention, teacher=args.teacher,
                                 exclude_visited=exclude_visited)
                 for d, e in envs.items()}
        oc = OptimConfig(lr=args.pretrain_lr, warmup=args.warmup, schedule=args.schedule, ema=args.ema)
        res["pretrain"] = train_nav(agent, venvs, out / "pretrain", args.pretrain_steps, "pretrain", oc, args.seed,
                                    config=meta, tasks=tuple(args.tasks), loss_cfg=loss, amp=args.amp,
                                    check_sync=args.check_sync, time_limit_min=args.time_limit, resume=resume)
        # the agent now holds the pretrained weights (trained, or loaded from OUT/pretrain on a resume);
        # DAgger starts from them (the trained ones, not their EMA) unless OUT/checkpoint.pt resumes it
    if args.steps:
        venvs = {d: VectorVLNEnv(e, args.batch, pair_walks=cfg.graph_attention, teacher=args.teacher,
                                 exclude_visited=exclude_visited)
                 for d, e in envs.items()}
        oc = OptimConfig(lr=args.lr, warmup=args.warmup, schedule=args.schedule, ema=args.ema)
        res["dagger"] = train_nav(agent, venvs, out, args.steps, "dagger", oc, args.seed, config=meta, loss_cfg=loss,
                                  amp=args.amp, check_sync=args.check_sync, time_limit_min=args.time_limit, resume=resume)
    elif args.pretrain_steps and _rank() == 0:   # pretraining only: its weights (and weight EMA) are the agent's
        pre = checkpoint.load(out / "pretrain" / "checkpoint.pt", "navigation")
        extra = {"model_ema": pre["model_ema"]} if "model_ema" in pre else {}
        checkpoint.save(out / "checkpoint.pt", kind="navigation", config={**meta, "loss": dataclasses.asdict(loss)},
                        model=agent.state_dict(), step=0, **extra)
    print(f"[train_nav] {res} -> {out / 'checkpoint.pt'}")
    return res


def cli() -> None:
    """The console command `ver-train-nav`: main() with input errors as one line and exit code 2."""
    from ver_sim.cli import run

    run(main)


if __name__ == "__main__":
    cli()
