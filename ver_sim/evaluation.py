"""Closed-loop evaluation and scoring of results files in the R2R results format.

Results: `[{"instr_id": str, "trajectory": [[viewpoint, heading, elevation], ...]}]`, the start
viewpoint first, consecutive viewpoints equal or joined by an edge (as the official R2R eval
requires); REVERIE adds "pred_objid". Metrics JSON: {"summary": {...}, "per_episode": {instr_id: {...}}}.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import geometry
from .episodes import Episode, goal_viewpoints
from .graph import NavGraph
from .io import atomic_write_json, atomic_write_text
from .metrics import score_r2r, score_reverie, summarize
from .progress import progress
from .scene.errors import SceneFormatError

R2R_KEYS = ("tl", "ne", "osr", "sr", "spl", "ndtw", "sdtw", "cls")
REVERIE_KEYS = ("tl", "osr", "sr", "spl", "rgs", "rgspl")
R4R_KEYS = ("tl", "ne", "sr", "cls", "ndtw", "sdtw")


def trajectory_entries(g: NavGraph, path: list[str]) -> list[list]:
    """[[vp, heading, elevation], ...]: the heading and elevation of arrival (the start: 0, 0)."""
    out = [[path[0], 0.0, 0.0]]
    for a, b in zip(path[:-1], path[1:]):
        if a == b:
            out.append([b, out[-1][1], 0.0])
            continue
        h, e, _ = geometry.relative_heading_elevation(g.position(a), g.position(b), 0.0, 0.0)
        out.append([b, float(np.mod(h, 2 * np.pi)), float(e)])
    return out


def _first_hop(g: NavGraph, path: list[str]) -> int | None:
    """The index of the first viewpoint of `path` reached along no edge from the one before it, or None."""
    for k, (a, b) in enumerate(zip(path[:-1], path[1:])):
        if a != b and not g.graph.has_edge(a, b):
            return k + 1
    return None


def check_episodes(episodes: list[Episode], graphs: dict[str, NavGraph], source: str = "episodes",
                   first_index: int = 0) -> None:
    """Every episode's scan has a graph, its reference path lies on the graph's viewpoints and walks along
    its edges, and its goal is reachable from its start: an episode that breaks one of these would be
    scored wrongly (distances to an unreachable goal, a path length over a missing edge)."""
    for i, ep in enumerate(episodes):
        where = f"episode {first_index + i} ({ep.instr_id})"
        g = graphs.get(ep.scan)
        if g is None:
            raise SceneFormatError(source, where, f"scan {ep.scan} has no connectivity graph",
                                   "add <scan>_connectivity.json or drop the scan's episodes")
        for k, v in enumerate(ep.path):
            if v not in g:
                raise SceneFormatError(source, f"{where} path[{k}]", f"viewpoint {v} is not in scan {ep.scan}'s graph")
        k = _first_hop(g, ep.path)
        if k is not None:
            raise SceneFormatError(source, f"{where} path[{k}]", f"the reference path hops from {ep.path[k - 1]} to "
                                   f"{ep.path[k]} along no edge of the graph", "a path lists every viewpoint it passes")
        if ep.path[-1] not in g.distances[ep.path[0]]:
            raise SceneFormatError(source, where, f"the goal {ep.path[-1]} cannot be reached from the start "
                                   f"{ep.path[0]} over the graph", "check the connectivity file's unobstructed flags")


def score_results(results: list[dict], episodes: list[Episode], graphs: dict[str, NavGraph], dataset: str = "r2r",
                  bboxes: dict | None = None, source: str = "results", partial: bool = False,
                  episodes_source: str = "episodes") -> dict:
    """Score a results list; a wrong file gets an error naming the entry and what is wrong. Every
    episode must be scored exactly once, unless `partial` (a subset; the summary says how many). The
    episodes are checked first (`check_episodes`)."""
    check_episodes(episodes, graphs, episodes_source)
    if dataset == "reverie" and not bboxes:
        raise SceneFormatError(source, "", "REVERIE scoring needs the object boxes (which viewpoints see the target)",
                               "pass --bboxes BBoxes.json (or the BBox folder)")
    by_id = {e.instr_id: e for e in episodes}
    per = {}
    for i, r in enumerate(results):
        where = f"entry {i}"
        if not isinstance(r, dict) or "instr_id" not in r or "trajectory" not in r:
            raise SceneFormatError(source, where, "needs 'instr_id' and 'trajectory'")
        iid = str(r["instr_id"])
        if iid not in by_id:
            raise SceneFormatError(source, f"{where} ({iid})", "unknown instr_id: no such episode in the split",
                                   "score a results file against the episodes it was made for")
        if iid in per:
            raise SceneFormatError(source, f"{where} ({iid})", "this episode is listed twice", "keep one entry per instr_id")
        ep = by_id[iid]
        g = graphs[ep.scan]
        traj = r["trajectory"]
        if not traj:
            raise SceneFormatError(source, f"{where} ({iid})", "empty trajectory")
        path = [t[0] if isinstance(t, (list, tuple)) else t for t in traj]
        for k, v in enumerate(path):
            if v not in g:
                raise SceneFormatError(source, f"{where} ({iid}) step {k}", f"viewpoint {v} is not in scan {ep.scan}")
        if path[0] != ep.start:
            raise SceneFormatError(source, f"{where} ({iid})", f"starts at {path[0]}, the episode starts at {ep.start}")
        k = _first_hop(g, path)
        if k is not None:
            raise SceneFormatError(source, f"{where} ({iid}) step {k}",
                                   f"jumps from {path[k - 1]} to {path[k]} along no edge", "list every viewpoint passed")
        D = g.distances
        if dataset == "reverie":
            goals = goal_viewpoints(bboxes or {}, ep.scan, ep.obj_id)
            if not goals:                        # no viewpoint sees the target: SR would be 0 whatever the agent does
                raise SceneFormatError(episodes_source, f"episode {ep.instr_id}", f"no viewpoint of the BBoxes sees "
                                       f"its target object {ep.obj_id} in scan {ep.scan}",
                                       "pass the BBoxes made with these episodes")
            per[iid] = score_reverie(D, path, ep.path, goals, r.get("pred_objid"), ep.obj_id)
        else:
            per[iid] = score_r2r(D, path, ep.path)
    missing = [e.instr_id for e in episodes if e.instr_id not in per]
    if missing and not partial:
        raise SceneFormatError(source, "", f"scores {len(per)} of the {len(episodes)} episodes; missing "
                               f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}",
                               "give a result for every episode, or --partial to score a subset")
    summary = summarize(per)
    summary["of"] = len(episodes)
    return {"summary": summary, "per_episode": per}


def markdown_table(rows: dict[str, dict], dataset: str) -> str:
    keys = {"reverie": REVERIE_KEYS, "r4r": R4R_KEYS}.get(dataset, R2R_KEYS)
    head = "| agent | episodes | " + " | ".join(k.upper() for k in keys) + " |"
    sep = "|---|---|" + "---|" * len(keys)
    lines = [head, sep]
    for name, s in rows.items():
        n = s.get("episodes", 0)
        count = f"{n} of {s['of']}" if s.get("of", n) != n else f"{n}"
        lines.append(f"| {name} | {count} | " + " | ".join(f"{s.get(k, float('nan')):.2f}" for k in keys) + " |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# Baseline agents (they need no pictures)


class RandomAgent:
    """Walks to a random unvisited neighbour (else any neighbour) for a random 3 to 6 steps, then stops;
    on REVERIE it names a random one of the objects visible where it stops (the chance level of RGS)."""

    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)

    def reset(self, obs, info):
        self.budget = int(self.rng.integers(3, 7))
        self.pred_objid = None

    def act(self, obs, info) -> int:
        if self.budget <= 0:
            if "objects" in obs and obs["objects"]["mask"].any():
                ids = obs["objects"]["id"][obs["objects"]["mask"] == 1]
                self.pred_objid = str(int(ids[int(self.rng.integers(len(ids)))]))
            return 0
        self.budget -= 1
        c = obs["candidates"]
        nodes = c["node"][c["mask"] == 1]
        fresh = [n for n in nodes if not obs["nodes"]["visited"][n]]
        pick = fresh if fresh else list(nodes)
        return int(pick[int(self.rng.integers(len(pick)))]) + 1


class ShortestPathAgent:
    """The oracle: the next viewpoint on the shortest path to the goal, STOP at the goal."""

    def __init__(self, env):
        self.env = env

    def reset(self, obs, info):
        pass

    def act(self, obs, info) -> int:
        env = self.env
        if env.cur == env.ep.goal:
            return 0
        nxt = env.g.shortest_path(env.cur, env.ep.goal)[1]
        return env.node_index[nxt] + 1


def run_closed_loop(env, agent, limit: int | None = None, desc: str = "episodes") -> list[dict]:
    """Run `agent` over the env's episodes in order; returns results in the R2R results format."""
    n = len(env.episodes) if limit is None else min(limit, len(env.episodes))
    results = []
    for i in progress(range(n), desc=desc, unit="ep"):
        obs, info = env.reset(options={"episode": i})
        agent.reset(obs, info)
        while True:
            obs, _, term, trunc, info = env.step(agent.act(obs, info))
            if term or trunc:
                break
        entry = {"instr_id": env.ep.instr_id, "trajectory": trajectory_entries(env.g, env.path())}
        if env.dataset == "reverie":
            entry["pred_objid"] = getattr(agent, "pred_objid", None)
        results.append(entry)
    return results


def write_outputs(out: str | Path, name: str, results: list[dict], scores: dict, dataset: str) -> None:
    out = Path(out)
    atomic_write_json(out / f"{name}_trajectories.json", results)
    atomic_write_json(out / f"{name}_metrics.json", scores, indent=1)
    atomic_write_text(out / f"{name}_metrics.md", markdown_table({name: scores["summary"]}, dataset))


def load_results(path: str | Path) -> list[dict]:
    try:
        data = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise SceneFormatError(path, f"line {e.lineno}", f"not valid JSON: {e.msg}") from None
    if not isinstance(data, list):
        raise SceneFormatError(path, "", "expected a JSON list of {instr_id, trajectory} entries")
    return data
