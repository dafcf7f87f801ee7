"""How well a navigation checkpoint fits: teacher-forced replays of a split's episodes.

    python diagnostics/diag_nav.py --ckpt out/runs/nav_full/checkpoint.pt --data out/nav10 \
        --split train --features oracle [--episodes 200] [--scans A,B] [--by-branch]

Walks each episode's reference path (the teacher's actions) and reports how often the fused
action p_hat's argmax is the teacher's action, the mean STOP probability (p_hat at the current
node) at the goal and elsewhere, and the learned fusion weight W_g (Eq. 9). With --by-branch: a table of
how often the fused p_hat, the global p_g (Eq. 8) and the local p2d (Eq. 6) each pick the teacher's
action, over all steps, at STOP, elsewhere and by step. With --r4r-segments (R4R): the fused agreement in each
part of the joined reference (the first R2R path, its end, the join, the second path, the goal). With --first-step: the first decision of each
episode only, grouped by how many of the start's edges lie in the sector its first words name ("turn
left": the generator's `_turn` sectors), with how often the agent's pick lies in that sector: does the
agent read the first turn, and where does it lose the first step?
"""
from __future__ import annotations

import argparse

from ver_model.diagnostics import by_branch, first_step, r4r_segments
from ver_model.train.closed_loop import WEIGHTS, load_agent
from ver_model.train.navigation import resolve_device, teacher_replay
from ver_sim.env import VLNEnv
from ver_sim.episodes.instructions import Vocab
from ver_sim.vector_env import TEACHERS, VectorVLNEnv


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
    ap.add_argument("--first-step", action="store_true", help="the first decision by the edges in its named sector")
    ap.add_argument("--r4r-segments", action="store_true",
                    help="R4R: agreement in each part of the joined path (first path, its end, the join, second path)")
    ap.add_argument("--weights", choices=WEIGHTS, default="auto", help="the checkpoint's weight EMA or trained weights")
    args = ap.parse_args(argv)
    agent, words, _ = load_agent(args.ckpt, resolve_device(args.device), weights=args.weights)
    from ver_sim.episodes import load_split

    eps = load_split(args.data, args.dataset, args.split)
    if args.scans:
        eps = [e for e in eps if e.scan in args.scans.split(",")]
    feats = args.features
    from ver_model.nav_setup import ORACLES, oracle_features

    if feats in ORACLES:
        feats = oracle_features(args.data, sorted({e.scan for e in eps}), tuple(agent.cfg.volume_shape), kind=feats)
    env = VLNEnv(args.data, args.dataset, args.split, obs_mode="features", features=feats, episodes=eps,
                 vocab=Vocab(list(words)) if words else None)
    step = max(1, len(eps) // args.episodes)
    episodes = list(range(0, len(eps), step))
    venv = VectorVLNEnv(env, args.batch, pair_walks=agent.cfg.graph_attention, teacher=args.teacher,
                        exclude_visited=agent.cfg.fusion != "revisit")
    if args.first_step:
        return first_step(agent, venv, episodes)
    if args.by_branch:
        return by_branch(agent, venv, episodes)
    if args.r4r_segments:
        if args.dataset != "r4r":
            raise SystemExit("--r4r-segments replays R4R episodes: give --dataset r4r")
        r2r = {e.path_id: e.path for e in load_split(args.data, "r2r", args.split)}
        return r4r_segments(agent, venv, episodes, r2r)
    res = teacher_replay(agent, venv, episodes)
    print(" ".join(f"{k} {v:.3f}" for k, v in res.items()))
    return res


if __name__ == "__main__":
    from ver_sim.cli import run      # input errors (a --device the machine lacks): one line, exit 2

    run(main)
