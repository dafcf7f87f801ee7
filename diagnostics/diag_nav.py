"""How well a navigation checkpoint fits: teacher-forced replays of a split's episodes.

    python benchmarks/diag_nav.py --ckpt out/runs/nav_full/checkpoint.pt --data out/nav10 \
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
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

from ver_model.train.closed_loop import WEIGHTS, load_agent  # noqa: E402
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
    from train_nav import ORACLES, oracle_features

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


def teacher_steps(agent, venv, episodes: list[int]):
    """Teacher-forced replays, venv.num_envs episodes at a time, without gradients: yields (step t, obs, the
    agent's decision d, the rows that are active and have a teacher action)."""
    import torch

    agent.eval()
    with torch.no_grad():
        for i in range(0, len(episodes), venv.num_envs):
            obs = agent.inputs(venv.reset(episodes[i:i + venv.num_envs]))
            state = agent.start(obs)
            for t in range(venv.max_steps):
                if not obs["active"].any():
                    break
                d = agent.step(state, obs)
                yield t, obs, d, torch.nonzero(obs["active"] & (obs["teacher"] >= 0)).flatten().tolist()
                obs = agent.inputs(venv.step(agent.to_env_actions(obs["teacher"].clamp(min=0), obs["current"])))


def by_branch(agent, venv, episodes: list[int]) -> dict:
    """Teacher agreement of the fused p_hat, the global p_g (Eq. 8) and the local p2d (Eq. 6: its argmax
    over [STOP] + candidates, mapped to node slots), over all steps, at STOP and elsewhere, and by step."""
    hits: dict[tuple, list[int]] = {}

    def add(key, branch, ok):
        h = hits.setdefault(key + (branch,), [0, 0])
        h[0] += int(ok)
        h[1] += 1

    for t, obs, d, rows in teacher_steps(agent, venv, episodes):
        local = d["slots"].gather(1, d["p2d"].masked_fill(~d["valid"], -1).argmax(1, keepdim=True))[:, 0]
        for r in rows:
            tt = int(obs["teacher"][r])
            stop = "at STOP" if tt == int(obs["current"][r]) else "elsewhere"
            for key in (("all steps",), (stop,), (f"step {min(t, 5)}",)):
                add(key, "fused", int(d["p_hat"][r].argmax()) == tt)
                if d["p_g"] is not None:
                    add(key, "global", int(d["p_g"][r].argmax()) == tt)
                add(key, "local", int(local[r]) == tt)
    keys = sorted({k[:-1] for k in hits}, key=lambda k: (not k[0].startswith("all"), k[0]))
    branches = [b for b in ("fused", "global", "local") if any(k[-1] == b for k in hits)]
    print("| steps | decisions | " + " | ".join(branches) + " |")
    print("|---|---|" + "---|" * len(branches))
    for k in keys:
        n = hits[k + ("fused",)][1]
        print(f"| {k[0]} | {n} | " + " | ".join(f"{100 * hits[k + (b,)][0] / n:.1f}" for b in branches) + " |")
    return {k: v[0] / v[1] for k, v in hits.items()}


R4R_SEGMENTS = ("first path: first step", "first path: inner steps", "first path's end (the teacher goes on)",
                "the join (shortest path between the two)", "second path: first step", "second path: inner steps",
                "the goal (STOP)")


def r4r_segment(t: int, first_end: int, second_start: int, last: int) -> str:
    """The part of a joined R4R reference that its viewpoint t lies in: path = first[:-1] + join + second[1:],
    first_end = len(first) - 1 and second_start = len(path) - len(second) (equal where the join has no edge:
    the decision there counts as the first path's end)."""
    if t == last:
        return R4R_SEGMENTS[6]
    if t == 0:
        return R4R_SEGMENTS[0]
    if t < first_end:
        return R4R_SEGMENTS[1]
    if t == first_end:
        return R4R_SEGMENTS[2]
    if t < second_start:
        return R4R_SEGMENTS[3]
    return R4R_SEGMENTS[4] if t == second_start else R4R_SEGMENTS[5]


def r4r_segments(agent, venv, episodes: list[int], r2r_paths: dict) -> dict:
    """Teacher-forced replays of R4R episodes: how often the fused p_hat picks the teacher's action in each part
    of the joined reference (R4R_SEGMENTS). r2r_paths: R2R path_id -> path of the same split (the records'
    first_path_id and second_path_id)."""
    def bounds(ep):
        try:
            first, second = (r2r_paths[ep.extra[k]] for k in ("first_path_id", "second_path_id"))
        except KeyError as e:
            raise SystemExit(f"R4R {ep.instr_id}: no R2R path {e} of this split (the record's "
                             f"first_path_id / second_path_id; R4R is made from the same split's R2R)")
        start2 = len(ep.path) - len(second)
        if ep.path[:len(first) - 1] != first[:-1] or ep.path[start2:] != second:
            raise SystemExit(f"R4R {ep.instr_id}: its path is not first[:-1] + join + second[1:] of R2R "
                             f"paths {ep.extra['first_path_id']} and {ep.extra['second_path_id']}")
        return len(first) - 1, start2, len(ep.path) - 1

    counts = {k: [0, 0] for k in R4R_SEGMENTS}
    for t, obs, d, rows in teacher_steps(agent, venv, episodes):
        pick = d["p_hat"].argmax(1)
        for r in rows:
            ep = venv.envs[r].ep
            first_end, start2, last = bounds(ep)
            if t > last or venv.envs[r].cur != ep.path[t]:
                raise SystemExit(f"R4R {ep.instr_id}: the replay left the reference at step {t} "
                                 f"(the teacher is not the path's)")
            c = counts[r4r_segment(t, first_end, start2, last)]
            c[0] += int(pick[r] == obs["teacher"][r])
            c[1] += 1
    print("| part of the R4R reference | decisions | agreement |")
    print("|---|---|---|")
    total = [sum(c[k] for c in counts.values()) for k in (0, 1)]
    for k, c in list(counts.items()) + [("all", total)]:
        print(f"| {k} | {c[1]} | " + (f"{100 * c[0] / c[1]:.1f} |" if c[1] else "— |"))
    return {k: c[0] / c[1] for k, c in counts.items() if c[1]}


def first_step(agent, venv, episodes: list[int], show: bool = True) -> dict:
    """The first decision of each episode against the sector its first words name: grouped by the number
    of the start's edges in that sector, the agreement with the teacher and the share of picks inside it
    (printed as a table with show)."""
    import torch
    from instruction_ceiling import first_turn

    from ver_sim import geometry
    from ver_sim.episodes.instructions import _turn

    rows: dict[str, list[int]] = {}                  # group -> [decisions, agree, in sector, candidates]
    agent.eval()
    with torch.no_grad():
        for i in range(0, len(episodes), venv.num_envs):
            obs = agent.inputs(venv.reset(episodes[i:i + venv.num_envs]))
            d = agent.step(agent.start(obs), obs)
            pick = d["p_hat"].argmax(1).tolist()
            for r in range(len(episodes[i:i + venv.num_envs])):
                env = venv.envs[r]
                first = first_turn(env.ep.instruction)
                start = env.g.position(env.cur)
                sector = {nb for nb in env.g.graph.neighbors(env.cur)
                          if _turn(float(geometry.direction_to_heading(env.g.position(nb) - start)) - env.heading)
                          == first}
                teacher = int(obs["teacher"][r])
                if env.nodes[teacher] not in sector:
                    raise SystemExit(f"{env.ep.scan} {env.ep.instr_id}: the teacher's first step is not in the sector "
                                     f"{first!r} of {env.ep.instruction!r}: the sector rule is not the generator's")
                n = len(sector)
                key = {1: "alone in its sector", 2: "2 edges in the sector"}.get(n, "3+ edges in the sector")
                chosen = env.nodes[pick[r]]
                g = rows.setdefault(key, [0, 0, 0, 0])
                g[0] += 1
                g[1] += int(pick[r] == teacher)
                g[2] += int(chosen in sector)
                g[3] += env.g.graph.degree(env.cur)
    if show:
        print("| first step | decisions | agreement | pick in the named sector | mean edges at the start |")
        print("|---|---|---|---|---|")
        total = [sum(g[k] for g in rows.values()) for k in range(4)]
        for key, g in sorted(rows.items()) + [("all", total)]:
            print(f"| {key} | {g[0]} | {100 * g[1] / g[0]:.1f} | {100 * g[2] / g[0]:.1f} | {g[3] / g[0]:.2f} |")
    return {k: {"decisions": g[0], "agreement": g[1] / g[0], "in_sector": g[2] / g[0]} for k, g in rows.items()}


if __name__ == "__main__":
    main()
