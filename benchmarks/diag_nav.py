"""How well a navigation checkpoint fits: teacher-forced replays of a split's episodes.

    python benchmarks/diag_nav.py --ckpt out/runs/nav_full/checkpoint.pt --data out/nbench \
        --split train --features out/features/train [--episodes 30]

Walks each episode's reference path (the teacher's actions) and reports how often the fused
action p_hat's argmax is the teacher's action, the mean STOP probability (p_hat at the current
node) at the goal and elsewhere, and the learned fusion weight W_g (Eq. 9).
"""
from __future__ import annotations

import argparse

import numpy as np
import torch

from ver_model.agent import AgentConfig, VERAgent
from ver_model.train import checkpoint
from ver_model.train.navigation import teacher_action
from ver_sim.env import VLNEnv


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--features", required=True)
    ap.add_argument("--split", default="train")
    ap.add_argument("--dataset", default="r2r")
    ap.add_argument("--episodes", type=int, default=30)
    args = ap.parse_args(argv)
    ck = checkpoint.load(args.ckpt, "navigation")
    cfg = AgentConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in ck["config"]["agent"].items()})
    agent = VERAgent(cfg)
    agent.load_state_dict(ck["model"])
    agent.eval()
    env = VLNEnv(args.data, args.dataset, args.split, obs_mode="features", features=args.features)
    stop_goal, stop_other, hits, steps = [], [], 0, 0
    with torch.no_grad():
        for i in range(0, len(env.episodes), max(1, len(env.episodes) // args.episodes)):
            obs, info = env.reset(options={"episode": i})
            ep = agent.start(obs)
            for _ in range(env.max_steps):
                d = agent.step(ep, obs, info)
                p = d["p_hat"] / d["p_hat"].sum()
                t = teacher_action(env)
                (stop_goal if t == d["current"] else stop_other).append(float(p[d["nodes"].index(d["current"])]))
                hits += int(d["nodes"][int(p.argmax())] == t)
                steps += 1
                if t == d["current"]:
                    break
                obs, _, _, _, info = env.step(agent.to_env_action(d, t, env.node_index))
    res = {"teacher_accuracy": hits / steps, "p_stop_at_goal": float(np.mean(stop_goal)),
           "p_stop_elsewhere": float(np.mean(stop_other)), "w_g": float(torch.sigmoid(agent.global_head.w_g))}
    print(" ".join(f"{k} {v:.3f}" for k, v in res.items()))
    return res


if __name__ == "__main__":
    main()
