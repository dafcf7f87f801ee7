"""Train the VER navigation agent in closed loop with DAgger on exported VER features.

    python scripts/train_nav.py --data BENCH --features FEATURES --out runs/nav [--steps 200] [--batch 8]
        [--no-volume-state] [--no-episodic-memory] [--neighbourhood 9] [--zero-visual]

FEATURES: a folder of <scan>.h5 from `scripts/eval_perception.py --export-features` covering the
split's scans. Resumes from OUT/checkpoint.pt. (The offline pretraining of §3.5 is not here yet.)
"""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from ver_model.agent import AgentConfig, VERAgent
from ver_model.train.navigation import train_dagger
from ver_sim.env import VLNEnv


def agent_config(env: VLNEnv, args) -> AgentConfig:
    c, z, y, x = env.observation_space["features"].shape
    return AgentConfig(dim=args.dim, feat_dim=c, volume_shape=(z, y, x), vocab_size=max(len(env.vocab), 2),
                       omega=args.neighbourhood, use_volume_state=not args.no_volume_state,
                       use_memory=not args.no_episodic_memory, zero_visual=args.zero_visual)


def add_agent_flags(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--dim", type=int, default=64)
    ap.add_argument("--neighbourhood", type=int, default=9, help="|Omega_n|: 4, 9, 16 or 25")
    ap.add_argument("--no-volume-state", action="store_true")
    ap.add_argument("--no-episodic-memory", action="store_true")
    ap.add_argument("--zero-visual", action="store_true", help="replace the VER by zeros (a diagnostic)")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--features", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--dataset", default="r2r")
    ap.add_argument("--split", default="train")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--seed", type=int, default=0)
    add_agent_flags(ap)
    args = ap.parse_args(argv)
    env = VLNEnv(args.data, args.dataset, args.split, obs_mode="features", features=args.features)
    cfg = agent_config(env, args)
    print(f"[train_nav] agent config: {json.dumps(dataclasses.asdict(cfg))}")
    agent = VERAgent(cfg)
    out = Path(args.out)
    res = train_dagger(agent, env, out, args.steps, args.batch, args.lr, args.seed,
                       config={"agent": dataclasses.asdict(cfg), "args": vars(args)})
    print(f"[train_nav] {res} -> {out / 'checkpoint.pt'}")
    return res


if __name__ == "__main__":
    main()
