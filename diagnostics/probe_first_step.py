"""Can the agent learn to read an instruction's first turn? A probe trained on the first decision only.

    python diagnostics/probe_first_step.py --data out/nav40p --features oracle --updates 600 --every 150 \
        [--held-out 4] [agent flags of train_nav.py, e.g. --dim 128 --text-layers 4]

Teacher-forced replays (diag_nav.py --first-step) show the trained agents pick an edge outside the sector the
first words name ("turn left") on about a quarter of the episodes whose reference edge is the only one in it.
This probe asks whether that is a matter of the budget (the first decision is a fifth of SAP's decisions, and
competes with every later one) or of the model: a fresh agent (the `small` preset unless flags say otherwise)
is trained with SAP's action losses (train/navigation.py `_step_losses`: fused and global cross-entropy, the
heatmap term) on the first decision of R2R episodes of the first N - H training houses only, mini-batches of
16, AdamW at the preset's pretraining rate with warm-up and cosine; every `--every` updates it is scored as
diag_nav.py --first-step scores a checkpoint, on the H held-out training houses (never val_unseen) and on as
many episodes of the training houses. `--first-clause-only` gives the agent only the instruction's first clause
("Turn left in the kitchen."), for training and scoring: it separates reading the turn from finding it.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from ver_model.agent import VERAgent
from ver_model.diagnostics import first_step
from ver_model.nav_setup import ORACLES, add_agent_flags, agent_config, apply_preset, oracle_features, set_feature_norm
from ver_model.train.navigation import LossConfig, OptimConfig, Stats, _step_losses, action_total, lr_at, resolve_device
from ver_sim.env import VLNEnv
from ver_sim.episodes import load_split
from ver_sim.vector_env import VectorVLNEnv


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--features", required=True, help="a feature folder or 'oracle'")
    ap.add_argument("--updates", type=int, default=600)
    ap.add_argument("--every", type=int, default=150)
    ap.add_argument("--held-out", type=int, default=4, help="the last H training houses are scored, not trained on")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lr", type=float, help="peak learning rate (default the preset's pretraining rate)")
    ap.add_argument("--first-clause-only", action="store_true", help="keep only the first clause of every instruction")
    ap.add_argument("--json", help="write the curve here too")
    add_agent_flags(ap)
    args = ap.parse_args(argv)
    apply_preset(args)
    device = resolve_device(args.device)
    houses = json.loads((Path(args.data) / "splits.json").read_text())["train"]
    if args.held_out < 1 or args.held_out >= len(houses):
        raise SystemExit(f"--held-out must be between 1 and {len(houses) - 1} (the benchmark has {len(houses)} training houses)")
    train_houses, held = set(houses[:-args.held_out]), set(houses[-args.held_out:])
    eps = load_split(args.data, "r2r", "train")
    if args.first_clause_only:
        eps = [dataclasses.replace(e, instruction=e.instruction.split(",")[0].rstrip(".") + ".") for e in eps]
    feats = args.features
    if feats in ORACLES:
        feats = oracle_features(args.data, sorted(houses), kind=feats)
    env_of = lambda keep: VLNEnv(args.data, "r2r", "train", obs_mode="features", features=feats,  # noqa: E731
                                 episodes=[e for e in eps if e.scan in keep])
    train_env, held_env = env_of(train_houses), env_of(held)
    cfg = agent_config(train_env, args, None, max(train_env.max_tokens, held_env.max_tokens))
    torch.manual_seed(args.seed)
    agent = VERAgent(cfg).to(device)
    set_feature_norm(agent, train_env, sorted(train_houses), args.feature_norm)
    venv = VectorVLNEnv(train_env, args.pretrain_batch)
    score_train = VectorVLNEnv(train_env, 16)
    score_held = VectorVLNEnv(held_env, 16)
    n_score = len(held_env.episodes)
    train_idx = np.linspace(0, len(train_env.episodes) - 1, n_score).round().astype(int).tolist()
    oc = OptimConfig(lr=args.lr or args.pretrain_lr, warmup=args.warmup, schedule=args.schedule)
    opt = torch.optim.AdamW(agent.parameters(), lr=oc.lr, weight_decay=oc.weight_decay)
    loss_cfg = LossConfig(focal_weight=args.focal_weight, sigma=args.sigma)
    rng = np.random.default_rng(args.seed)
    curve, t0 = [], time.time()
    for step in range(args.updates + 1):
        if step % args.every == 0 or step == args.updates:
            row = {"updates": step, "seconds": round(time.time() - t0, 1)}
            for name, v, idx in (("held_out", score_held, list(range(n_score))), ("train", score_train, train_idx)):
                res = first_step(agent, v, idx, show=False)
                alone = res.get("alone in its sector", {})
                n = sum(g["decisions"] for g in res.values())
                row[name] = {"agreement": sum(g["agreement"] * g["decisions"] for g in res.values()) / n,
                             "in_sector": sum(g["in_sector"] * g["decisions"] for g in res.values()) / n,
                             "alone_agreement": alone.get("agreement")}
            curve.append(row)
            print(json.dumps(row), flush=True)
        if step == args.updates:
            break
        agent.train()
        for g in opt.param_groups:
            g["lr"] = lr_at(step, args.updates, oc)
        obs = agent.inputs(venv.reset(rng.integers(len(train_env.episodes), size=venv.num_envs).tolist()))
        d = agent.step(agent.start(obs), obs)
        st = Stats(device)
        _step_losses(d, obs, st, loss_cfg, action_loss=True, og=False)
        loss = action_total(st)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(agent.parameters(), oc.clip)
        opt.step()
    print("| updates | held-out: agreement / pick in the named sector / alone in its sector | training houses: the same |")
    print("|---|---|---|")
    for r in curve:
        cells = [f"{100 * r[k]['agreement']:.1f} / {100 * r[k]['in_sector']:.1f} / "
                 f"{100 * (r[k]['alone_agreement'] or 0):.1f}" for k in ("held_out", "train")]
        print(f"| {r['updates']} | {cells[0]} | {cells[1]} |")
    if args.json:
        Path(args.json).write_text(json.dumps(curve, indent=1))
    return curve


if __name__ == "__main__":
    from ver_sim.cli import run      # input errors (a --device the machine lacks): one line, exit 2

    run(main)
