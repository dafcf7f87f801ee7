"""Train the VER navigation agent: offline pretraining, then DAgger in closed loop, on exported VER features.

    python scripts/train_nav.py --data BENCH --features FEATURES --out runs/nav [--dataset r2r reverie]
        [--pretrain-steps 300] [--tasks mlm sap og] [--steps 200] [--batch 8]
        [--no-volume-state] [--no-episodic-memory] [--neighbourhood 9] [--zero-visual]
    torchrun --nproc_per_node 2 scripts/train_nav.py ...   (gloo on CPU; gradients averaged over ranks)

FEATURES: a folder of <scan>.h5 from `scripts/eval_perception.py --export-features` covering the
split's scans. Live mode: `--perception CKPT` instead renders rgbd views (`--view-size`) and computes
the VER with the frozen perception model at every step (slower; the same modules). Pretraining (§3.5: MLM, SAP, and OG on REVERIE, one task per mini-batch at equal
ratios) writes OUT/pretrain/; DAgger starts from it and writes OUT/. Both resume from their checkpoints.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import torch

from ver_model.agent import AgentConfig, VERAgent
from ver_model.train import checkpoint
from ver_model.train.navigation import train_nav
from ver_sim.env import VLNEnv


def feature_shape(env: VLNEnv, perception=None, level: int = 0) -> tuple[int, int, int, int]:
    if "features" in env.observation_space.spaces:
        return env.observation_space["features"].shape
    from ver_model.encoder import level_shapes

    return (perception.cfg.model.dim, *level_shapes(perception.cfg.model)[level])


def agent_config(env: VLNEnv, args, perception=None) -> AgentConfig:
    c, z, y, x = feature_shape(env, perception, getattr(args, "level", 0))
    return AgentConfig(dim=args.dim, feat_dim=c, volume_shape=(z, y, x), vocab_size=max(len(env.vocab), 2),
                       omega=args.neighbourhood, use_volume_state=not args.no_volume_state,
                       use_memory=not args.no_episodic_memory, zero_visual=args.zero_visual, bert=args.bert)


def add_agent_flags(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--dim", type=int, default=64)
    ap.add_argument("--neighbourhood", type=int, default=9, help="|Omega_n|: 4, 9, 16 or 25")
    ap.add_argument("--no-volume-state", action="store_true")
    ap.add_argument("--no-episodic-memory", action="store_true")
    ap.add_argument("--zero-visual", action="store_true", help="replace the VER by zeros (a diagnostic)")
    ap.add_argument("--vocab", help="a local word vocabulary file (one word a line; default DATA/R2R/vocab.txt)")
    ap.add_argument("--perception", help="live mode: a perception checkpoint; the env renders rgbd and the agent "
                                         "computes the VER itself (instead of --features)")
    ap.add_argument("--level", type=int, default=0, help="live mode: the encoder level the agent reads")
    ap.add_argument("--view-size", type=int, default=96, help="live mode: width and height of the 36 rendered views "
                                                               "(those the perception model was trained on)")
    ap.add_argument("--bert", help="a local BERT folder (transformers' save_pretrained) as the text encoder; "
                                   "needs the optional `transformers` package")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--features", help="exported VER features (or give --perception for live mode)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--dataset", nargs="+", default=["r2r"], choices=["r2r", "reverie", "r4r"])
    ap.add_argument("--split", default="train")
    ap.add_argument("--pretrain-steps", type=int, default=0, help="offline pretraining mini-batches (0: none)")
    ap.add_argument("--tasks", nargs="+", default=["mlm", "sap", "og"], help="pretraining tasks")
    ap.add_argument("--pretrain-lr", type=float, default=1e-3)
    ap.add_argument("--steps", type=int, default=200, help="DAgger mini-batches")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--check-sync", action="store_true", help="under torchrun: compare the ranks' weights every step")
    add_agent_flags(ap)
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if not (args.features or args.perception):
        raise SystemExit("give --features (exported VER) or --perception (live mode)")
    perception = None
    if args.perception:
        from ver_model.perception import load_perception

        perception = load_perception(args.perception)
    mode = "features" if args.features else "rgbd"
    from ver_sim.render import CameraRig

    rig = CameraRig(width=args.view_size, height=args.view_size)
    envs = {d: VLNEnv(args.data, d, args.split, obs_mode=mode, features=args.features, vocab=args.vocab, rig=rig)
            for d in args.dataset}
    first = envs[args.dataset[0]]
    cfg = agent_config(first, args, perception)
    print(f"[train_nav] agent config: {json.dumps(dataclasses.asdict(cfg))} ({mode} mode)")
    torch.manual_seed(args.seed)
    agent = VERAgent(cfg)
    if perception is not None:
        agent.attach_encoder(perception, args.level)
    out = Path(args.out)
    meta = {"agent": dataclasses.asdict(cfg), "args": vars(args)}
    res = {}
    if args.pretrain_steps:
        res["pretrain"] = train_nav(agent, envs, out / "pretrain", args.pretrain_steps, "pretrain", args.batch,
                                    args.pretrain_lr, args.seed, config=meta, tasks=tuple(args.tasks),
                                    check_sync=args.check_sync)
        # the agent now holds the pretrained weights (trained, or loaded from OUT/pretrain on a resume);
        # DAgger starts from them unless OUT/checkpoint.pt resumes it
    if args.steps:
        res["dagger"] = train_nav(agent, envs, out, args.steps, "dagger", args.batch, args.lr, args.seed,
                                  config=meta, check_sync=args.check_sync)
    elif args.pretrain_steps:
        checkpoint.save(out / "checkpoint.pt", kind="navigation", config=meta, model=agent.state_dict(), step=0)
    print(f"[train_nav] {res} -> {out / 'checkpoint.pt'}")
    return res


if __name__ == "__main__":
    main()
