"""The torch-side functions of the diagnostics (diagnostics/*.py print their tables; the tests call these).

- per_class_iou (diagnostics/fit_fixed_batch.py): the per-class IoU of an occupancy argmax;
- box_errors (diagnostics/diag_boxes.py): for every ground-truth box, the query box that overlaps it best and how
  far off its centre, sizes and yaw are;
- KINDS, label_table (diagnostics/diag_dagger.py): what DAgger's student rollouts teach (equ:finetune1): the
  teacher's labels along teacher-forced and student rollouts, grouped by kind (STOP, a candidate, a far node);
- teacher_steps, by_branch, R4R_SEGMENTS, r4r_segment, r4r_segments, first_step (diagnostics/diag_nav.py):
  teacher-forced replays of a navigation checkpoint: the agreement of the fused p_hat, the global p_g (Eq. 8) and
  the local p2d (Eq. 6) with the teacher, per part of a joined R4R reference, and at the first decision against the
  sector the instruction's first words name.
"""
from __future__ import annotations

import numpy as np
import torch

from ver_sim.categories import CLASS_NAMES, IGNORE
from ver_sim.geometry import box3d_iou, points_in_boxes

from .train.navigation import next_choice


def per_class_iou(logits: torch.Tensor, target: torch.Tensor) -> dict[str, float]:
    """IoU (%) of the argmax for each class present in the target (IGNORE cells left out)."""
    pred, valid = logits.argmax(1), target != IGNORE
    out = {}
    for k in range(1, logits.shape[1]):
        gt = (target == k) & valid
        if gt.any():
            p = (pred == k) & valid
            out[CLASS_NAMES[k]] = 100.0 * float((gt & p).sum()) / float((gt | p).sum())
    return out


def box_errors(q: np.ndarray, gt: np.ndarray, refs: np.ndarray | None, q_cls: np.ndarray | None = None,
               gt_cls: np.ndarray | None = None, ref_cls: np.ndarray | None = None) -> list[list[float]]:
    """Per ground-truth box [G, 7], of the query box [Q, 7] that overlaps it best: [IoU, centre error xy (m), z (m),
    |log size ratio| dx, dy, dz, yaw error (deg, modulo a half turn), distance to the nearest start point refs [R, 3]
    (nan without), distance to the nearest query box centre, 1 if that query's top class q_cls [Q] is the box's
    gt_cls [G] else 0 (nan without), 1 if the box holds a start point of its own class ref_cls [R] else 0 (nan
    without)]."""
    iou = box3d_iou(q, gt)                                              # (Q, G)
    inside = points_in_boxes(refs, gt) if refs is not None and ref_cls is not None else None     # (R, G)
    rows = []
    for g, k in enumerate(iou.argmax(0)):
        b, t = q[k], gt[g]
        dyaw = np.abs((b[6] - t[6] + np.pi / 2) % np.pi - np.pi / 2)
        rows.append([iou[k, g], np.linalg.norm(b[:2] - t[:2]), abs(b[2] - t[2]), *np.abs(np.log(b[3:6] / t[3:6])),
                     np.degrees(dyaw), np.linalg.norm(refs - t[:3], axis=1).min() if refs is not None else np.nan,
                     np.linalg.norm(q[:, :3] - t[:3], axis=1).min(),
                     float(q_cls[k] == gt_cls[g]) if q_cls is not None else np.nan,
                     float((inside[:, g] & (ref_cls == gt_cls[g])).any()) if inside is not None else np.nan])
    return rows


KINDS = ("stop", "candidate", "far")


def label_table(agent, venv, episodes: list[list[int]], feedback: str, generator: torch.Generator) -> dict:
    """-> {kind: [(nll p_hat, nll p_g, agrees, p STOP)]} over the rollouts of these episode batches."""
    rows: dict[str, list[tuple]] = {k: [] for k in KINDS}
    with torch.no_grad():
        for idx in episodes:
            obs = agent.inputs(venv.reset(idx))
            state = agent.start(obs)
            for _ in range(venv.max_steps):
                if not obs["active"].any():
                    break
                d = agent.step(state, obs)
                teacher, cur = obs["teacher"], obs["current"]
                for b in torch.nonzero(obs["active"] & (teacher >= 0)).flatten().tolist():
                    t, c = int(teacher[b]), int(cur[b])
                    local = bool(((d["slots"][b] == t) & d["valid"][b]).any())
                    kind = "stop" if t == c else "candidate" if local else "far"
                    pg = float(d["p_g"][b, t]) if d["p_g"] is not None else float("nan")
                    rows[kind].append((-np.log(max(float(d["p_hat"][b, t]), 1e-8)), -np.log(max(pg, 1e-8)),
                                       int(d["p_hat"][b].argmax()) == t, float(d["p_hat"][b, c])))
                choice = next_choice(agent, d, obs, feedback, generator, end_at_goal=True)
                obs = agent.inputs(venv.step(agent.to_env_actions(choice, cur)))
    return rows


def teacher_steps(agent, venv, episodes: list[int]):
    """Teacher-forced replays, venv.num_envs episodes at a time, without gradients: yields (step t, obs, the
    agent's decision d, the rows that are active and have a teacher action)."""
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
    from ver_sim import geometry
    from ver_sim.episodes.ceiling import first_turn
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
