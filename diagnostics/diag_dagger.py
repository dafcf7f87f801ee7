"""What DAgger's student rollouts teach: the teacher's labels along teacher-forced and student rollouts.

    python diagnostics/diag_dagger.py --ckpt out/sweep40p/F0_r2r300/checkpoint.pt --data out/nav40p \
        --scans A,B,... [--batches 4] [--student sample]

Rolls out the same random training episodes (the sweep's 36 houses by default: the first N-4 of the
benchmark's training houses) twice, once following the teacher and once as DAgger's student does
(`--student`: sampling from p_hat or its argmax, ended at the goal as in training), and groups every
decision by the teacher's label: STOP (the agent stands at the goal or the reference's end), a
candidate (a neighbour of the current viewpoint) or a far node of the memory graph (the expert's
way back after a wrong step). Per group: decisions, the NLL of the fused p_hat and of the global p_g
at the teacher's node, the fused argmax's agreement with the teacher, the fused STOP probability.
Pretraining (SAP) sees the teacher's rollouts only, DAgger (equ:finetune1) both.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from ver_model.diagnostics import KINDS, label_table
from ver_model.train.closed_loop import load_agent
from ver_model.train.navigation import resolve_device
from ver_sim.env import VLNEnv
from ver_sim.episodes.instructions import Vocab
from ver_sim.vector_env import VectorVLNEnv


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--scans", help="training houses to draw from (default: the sweep's, all but the last 4)")
    ap.add_argument("--batches", type=int, default=4, help="mini-batches of 16 episodes")
    ap.add_argument("--student", choices=["sample", "argmax"], default="sample")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    agent, words, _ = load_agent(args.ckpt, resolve_device("cpu"))
    agent.train()                                          # as in training (the preset has no dropout)
    from ver_model.nav_setup import oracle_features
    from ver_sim.episodes import load_split

    scans = args.scans.split(",") if args.scans else json.loads((Path(args.data) / "splits.json").read_text())["train"][:-4]
    eps = [e for e in load_split(args.data, "r2r", "train") if e.scan in scans]
    feats = oracle_features(args.data, sorted({e.scan for e in eps}), tuple(agent.cfg.volume_shape))
    env = VLNEnv(args.data, "r2r", "train", obs_mode="features", features=feats, episodes=eps,
                 vocab=Vocab(list(words)) if words else None)
    venv = VectorVLNEnv(env, 16, teacher="path")
    rng = np.random.default_rng(args.seed)
    batches = [rng.integers(len(eps), size=16).tolist() for _ in range(args.batches)]
    out = {}
    print("| rollout | teacher's label | decisions | share | NLL p_hat | NLL p_g | agreement | p(STOP) |")
    print("|---|---|---|---|---|---|---|---|")
    for feedback in ("teacher", args.student):
        rows = label_table(agent, venv, batches, feedback, torch.Generator().manual_seed(args.seed))
        n = sum(len(v) for v in rows.values())
        for kind in KINDS:
            if not rows[kind]:
                continue
            a = np.asarray(rows[kind], float)
            nll, nll_g, agree, stop = a.mean(0)
            out[f"{feedback}/{kind}"] = {"decisions": len(a), "nll": nll, "nll_g": nll_g, "agreement": agree, "p_stop": stop}
            print(f"| {feedback} | {kind} | {len(a)} | {len(a) / n:.3f} | {nll:.2f} | {nll_g:.2f} | {agree:.2f} | {stop:.3f} |")
    return out


if __name__ == "__main__":
    main()
