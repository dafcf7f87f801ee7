"""How well a navigation checkpoint fits: teacher-forced replays of a split's episodes.

    python benchmarks/diag_nav.py --ckpt out/runs/nav_full/checkpoint.pt --data out/nav10 \
        --split train --features oracle [--episodes 200] [--scans A,B] [--by-branch]

Walks each episode's reference path (the teacher's actions) and reports how often the fused
action p_hat's argmax is the teacher's action, the mean STOP probability (p_hat at the current
node) at the goal and elsewhere, and the learned fusion weight W_g (Eq. 9). With --by-branch: a table of
how often the fused p_hat, the global p_g (Eq. 8) and the local p2d (Eq. 6) each pick the teacher's
action, over all steps, at STOP, elsewhere and by step.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

from ver_model.train.closed_loop import load_agent  # noqa: E402
from ver_model.train.navigation import resolve_device, teacher_replay  # noqa: E402
from ver_sim.env import VLNEnv  # noqa: E402
from ver_sim.episodes.instructions import Vocab  # noqa: E402
from ver_sim.vector_env import TEACHERS, VectorVLNEnv  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--features", required=True, help="a feature folder or 'oracle'")
    ap.add_argument("--split", default="train")
    ap.add_argument("--dataset", default="r2r")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--scans")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--teacher", choices=TEACHERS, default="path", help="the expert replayed (see train_nav.py)")
    ap.add_argument("--by-branch", action="store_true", help="agreement of p_hat, p_g and p2d, at STOP, by step")
    args = ap.parse_args(argv)
    agent, words, _ = load_agent(args.ckpt, resolve_device(args.device))
    from ver_sim.episodes import load_split

    eps = load_split(args.data, args.dataset, args.split)
    if args.scans:
        eps = [e for e in eps if e.scan in args.scans.split(",")]
    feats = args.features
    from train_nav import ORACLES, oracle_features

    if feats in ORACLES:
        feats = oracle_features(args.data, sorted({e.scan for e in eps}), tuple(agent.cfg.volume_shape), kind=feats)
    env = VLNEnv(args.data, args.dataset, args.split, obs_mode="features", features=feats, episodes=eps,
                 vocab=Vocab(list(words)) if words else None)
    step = max(1, len(eps) // args.episodes)
    episodes = list(range(0, len(eps), step))
    if args.by_branch:
        return by_branch(agent, VectorVLNEnv(env, args.batch, pair_walks=agent.cfg.graph_attention, teacher=args.teacher), episodes)
    res = teacher_replay(agent, VectorVLNEnv(env, args.batch, pair_walks=agent.cfg.graph_attention, teacher=args.teacher), episodes)
    print(" ".join(f"{k} {v:.3f}" for k, v in res.items()))
    return res


def by_branch(agent, venv, episodes: list[int]) -> dict:
    """Teacher agreement of the fused p_hat, the global p_g (Eq. 8) and the local p2d (Eq. 6: its argmax
    over [STOP] + candidates, mapped to node slots), over all steps, at STOP and elsewhere, and by step."""
    import torch

    hits: dict[tuple, list[int]] = {}

    def add(key, branch, ok):
        h = hits.setdefault(key + (branch,), [0, 0])
        h[0] += int(ok)
        h[1] += 1

    agent.eval()
    with torch.no_grad():
        for i in range(0, len(episodes), venv.num_envs):
            obs = agent.inputs(venv.reset(episodes[i:i + venv.num_envs]))
            state = agent.start(obs)
            for t in range(venv.max_steps):
                if not obs["active"].any():
                    break
                d = agent.step(state, obs)
                local = d["slots"].gather(1, d["p2d"].masked_fill(~d["valid"], -1).argmax(1, keepdim=True))[:, 0]
                for r in torch.nonzero(obs["active"] & (obs["teacher"] >= 0)).flatten().tolist():
                    tt = int(obs["teacher"][r])
                    stop = "at STOP" if tt == int(obs["current"][r]) else "elsewhere"
                    for key in (("all steps",), (stop,), (f"step {min(t, 5)}",)):
                        add(key, "fused", int(d["p_hat"][r].argmax()) == tt)
                        if d["p_g"] is not None:
                            add(key, "global", int(d["p_g"][r].argmax()) == tt)
                        add(key, "local", int(local[r]) == tt)
                batch = venv.step(agent.to_env_actions(obs["teacher"].clamp(min=0), obs["current"]))
                obs = agent.inputs(batch)
    keys = sorted({k[:-1] for k in hits}, key=lambda k: (not k[0].startswith("all"), k[0]))
    branches = [b for b in ("fused", "global", "local") if any(k[-1] == b for k in hits)]
    print("| steps | decisions | " + " | ".join(branches) + " |")
    print("|---|---|" + "---|" * len(branches))
    for k in keys:
        n = hits[k + ("fused",)][1]
        print(f"| {k[0]} | {n} | " + " | ".join(f"{100 * hits[k + (b,)][0] / n:.1f}" for b in branches) + " |")
    return {k: v[0] / v[1] for k, v in hits.items()}


if __name__ == "__main__":
    main()
