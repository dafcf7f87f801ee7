"""How well a navigation checkpoint fits: teacher-forced replays of a split's episodes.

    python benchmarks/diag_nav.py --ckpt out/runs/nav_full/checkpoint.pt --data out/nav10 \
        --split train --features oracle [--episodes 200] [--scans A,B]

Walks each episode's reference path (the teacher's actions) and reports how often the fused
action p_hat's argmax is the teacher's action, the mean STOP probability (p_hat at the current
node) at the goal and elsewhere, and the learned fusion weight W_g (Eq. 9).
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
from ver_sim.vector_env import VectorVLNEnv  # noqa: E402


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
    args = ap.parse_args(argv)
    agent, words, _ = load_agent(args.ckpt, resolve_device(args.device))
    from ver_sim.episodes import load_split

    eps = load_split(args.data, args.dataset, args.split)
    if args.scans:
        eps = [e for e in eps if e.scan in args.scans.split(",")]
    feats = args.features
    if feats == "oracle":
        from train_nav import oracle_features

        feats = oracle_features(args.data, sorted({e.scan for e in eps}), tuple(agent.cfg.volume_shape))
    env = VLNEnv(args.data, args.dataset, args.split, obs_mode="features", features=feats, episodes=eps,
                 vocab=Vocab(list(words)) if words else None)
    step = max(1, len(eps) // args.episodes)
    res = teacher_replay(agent, VectorVLNEnv(env, args.batch), list(range(0, len(eps), step)))
    print(" ".join(f"{k} {v:.3f}" for k, v in res.items()))
    return res


if __name__ == "__main__":
    main()
