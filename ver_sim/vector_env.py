"""B navigation episodes side by side: the batch a batched agent reads, one code path for B = 1 and B = 32.

    venv = VectorVLNEnv(VLNEnv(data, "r2r", "train", obs_mode="features", features=DIR), num_envs=32)
    batch = venv.reset([0, 1, ..., 31])          # episode indices (fewer than num_envs leaves slots idle)
    batch = venv.step(actions)                   # (B,) env actions; an idle or finished slot's is ignored

Every slot is a shallow copy of one `VLNEnv` (`copy.copy`): episodes, graphs, vocabulary and feature
cache are shared, the episode state (position, observed nodes, trajectory) is the slot's own. A slot
whose episode ends (STOP or the step limit) stays finished until `reset_slot` gives it a new episode,
so a closed-loop evaluation keeps B episodes running and a training rollout runs B to their end.

The batch is a dict of numpy arrays with a leading B axis, padded and masked (nothing here imports
torch). Node tables are the slots' own observed-node tables (`VLNEnv.nodes`, in the order first
observed), cut to the longest in the batch: node slot k of row b is `envs[b].nodes[k]`, env action
k + 1. Keys:
  active (B,) bool: the slot runs an episode that has not ended
  current (B,) int64: the current viewpoint's node slot (its action is STOP)
  position (B, 3), heading (B,)
  cand_node (B, N) int64 (-1 = padding), cand_pos (B, N, 3) volume frame, cand_mask (B, N) bool
  node_pos (B, V, 3) world, node_visited (B, V) bool, node_mask (B, V) bool
  node_dist (B, V) float32, node_hops (B, V) float32: the shortest walk from the current viewpoint to
    each node on the graph observed so far (`VLNEnv.seen`: the edges of the visited viewpoints), in m
    and in edges (DUET's gmap position features)
  node_pair_dist (B, V, V) float32 (only with pair_walks=True): the same walk between every two observed
    nodes (DUET's gmap_pair_dists, for its graph-aware attention); 0 on padding
  travelled (B,) float32: metres walked so far along the trajectory (`VLNEnv.walked`; the agent's progress cue)
  tokens (B, L) int64 (0 = padding), instruction: list of B strings
  teacher (B,) int64: the expert's node slot (see `teacher_node`); -1 for an idle slot
  features (B, C, Z, Y, X) float32 (obs_mode 'features'); rgb, depth, intrinsic_cv, extrinsic_cv (obs_mode 'rgbd')
  obj_id (B, K) int64 (-1 = padding), obj_box (B, K, 7), obj_mask (B, K) bool (REVERIE)
  obj_target (B,) int64: the slot of the episode's target object among the visible ones, -1 if not visible
"""
from __future__ import annotations

import copy
from typing import Sequence

import networkx as nx
import numpy as np

from .env import VLNEnv, check_count


TEACHERS = ("path", "first_visits", "goal")


def teacher_node(env: VLNEnv, exclude_visited: bool = True, teacher: str = "path") -> int:
    """The expert's action as a node slot. "goal", DUET's goal-directed expert: STOP (the current slot)
    at the goal, else the observed node j (unvisited if `exclude_visited`) minimising d(cur, j) + d(j, goal);
    ties go to a neighbour of the current viewpoint, then to the node nearer the goal. "path" (default),
    DUET's `_teacher_action_r4r`, which its R2R training uses too: while the walk so far is the start of
    the reference path, the reference's next viewpoint (STOP at its end), else the goal-directed expert.
    R4R's references are not shortest paths (their goal is often near the start), and an R2R reference
    describes one of the tied shortest paths, so the goal-directed expert can teach a route other than
    the one the instruction describes.
    "first_visits": the path teacher for an action space where visited nodes are no targets (`masked`
    fusion, DUET's). 89% of R4R val_unseen references walk back over viewpoints they passed, and the path
    teacher's label there is a visited node: no legal action, so no loss term, on 24% of the references'
    steps. This teacher reads the reference as the order of its first visits: while the walk's targets are
    the start of that order, the next one (observed: the viewpoint before it on the reference is visited), the
    walk going back over visited viewpoints in one action as the agent does; STOP once every viewpoint of
    the reference is visited (the end rule "duet" takes a STOP back to the best STOP score where the goal is
    an earlier viewpoint), else the goal-directed expert. On a reference that never goes back (R2R's), walked
    one viewpoint per action, it is the path teacher (a jump over unvisited viewpoints of the reference hands
    over to the goal-directed expert, where the path teacher would go on along the reference)."""
    if teacher not in TEACHERS:
        raise ValueError(f"teacher must be one of {TEACHERS}, got {teacher!r}")
    cur, goal = env.cur, env.ep.goal
    ref = env.ep.path
    if teacher == "first_visits" and len(ref) > 1:
        order = list(dict.fromkeys(ref))                                  # the reference's first visits
        mine = list(dict.fromkeys(sub[-1] for sub in env.trajectory))     # the walk's targets, start first
        if cur == mine[-1] and mine == order[: len(mine)]:
            if len(mine) == len(order):
                return env.node_index[cur]
            if order[len(mine)] in env.node_index:
                return env.node_index[order[len(mine)]]
    if teacher == "path" and len(ref) > 1:
        walked = env.path()
        if walked == ref[: len(walked)]:
            if len(walked) == len(ref):
                return env.node_index[cur]
            return env.node_index[ref[len(walked)]]       # a neighbour of cur: always observed
    if cur == goal:
        return env.node_index[cur]
    D = env.g.distances
    near = set(env.g.graph.neighbors(cur))
    best, key = -1, None
    for j, v in enumerate(env.nodes):
        if v == cur or (exclude_visited and v in env.visited):
            continue
        k = (round(D[cur][v] + D[v][goal], 6), v not in near, D[v][goal])
        if key is None or k < key:
            best, key = j, k
    if best < 0:        # every observed node visited: the next viewpoint of the shortest path
        best = env.node_index[env.g.shortest_path(cur, goal)[1]]
    return best


def observed_walks(env: VLNEnv) -> tuple[np.ndarray, np.ndarray]:
    """(length in m, edges) of the shortest walk from the current viewpoint to each observed node
    (`env.nodes` order) on the observed graph `env.seen`; every observed node is a neighbour of a
    visited one, so every one is reached."""
    n = len(env.nodes)
    d, h = np.zeros(n, np.float32), np.zeros(n, np.float32)
    if env.cur not in env.seen:          # a viewpoint without edges: it is the only node
        return d, h
    dist, path = nx.single_source_dijkstra(env.seen, env.cur, weight="weight")
    for k, v in enumerate(env.nodes):
        d[k], h[k] = dist[v], len(path[v]) - 1
    return d, h


def pair_walks(env: VLNEnv) -> np.ndarray:
    """(n, n) float32: the shortest walk in m between every two observed nodes on `env.seen`."""
    n = len(env.nodes)
    if env.cur not in env.seen:
        return np.zeros((n, n), np.float32)
    return nx.floyd_warshall_numpy(env.seen, nodelist=env.nodes, weight="weight").astype(np.float32)


class VectorVLNEnv:
    def __init__(self, env: VLNEnv, num_envs: int, exclude_visited: bool = True, pair_walks: bool = False,
                 teacher: str = "path"):
        """env: a VLNEnv, or gymnasium.make("VER/VLN-v0", ...)'s wrapped one (its `unwrapped` VLNEnv is used)."""
        if not isinstance(env, VLNEnv) and isinstance(getattr(env, "unwrapped", None), VLNEnv):
            env = env.unwrapped                 # the README's gymnasium.make: wrappers around the VLNEnv
        if not isinstance(env, VLNEnv):
            raise TypeError(f"VectorVLNEnv takes a VLNEnv (or gymnasium.make('VER/VLN-v0', ...)), got {type(env).__name__}")
        num_envs = check_count(num_envs, "num_envs")
        if teacher not in TEACHERS:
            raise ValueError(f"teacher must be one of {TEACHERS}, got {teacher!r}")
        self.teacher = teacher                  # the expert of the batch's `teacher` (see teacher_node)
        self.single = env
        self.num_envs = num_envs
        self.exclude_visited = exclude_visited
        self.pair_walks = pair_walks            # node_pair_dist in the batch (an agent with graph attention)
        self.envs = [copy.copy(env) for _ in range(num_envs)]
        self.active = np.zeros(num_envs, bool)
        self.episode = np.full(num_envs, -1, np.int64)
        self._obs: list[dict | None] = [None] * num_envs
        self.infos: list[dict | None] = [None] * num_envs

    @property
    def episodes(self):
        return self.single.episodes

    @property
    def max_steps(self) -> int:
        return self.single.max_steps

    # ---- episodes ---------------------------------------------------------------------
    def reset(self, episodes: Sequence[int]) -> dict:
        """Start the given episodes in slots 0..len-1; the other slots go idle. -> the batch."""
        if len(episodes) > self.num_envs:
            raise ValueError(f"{len(episodes)} episodes for {self.num_envs} slots")
        for e in episodes:
            check_count(e, "an episode index", 0)
        self.active[:] = False
        self.episode[:] = -1
        for i, e in enumerate(episodes):
            self._start(i, int(e))
        return self.batch()

    def reset_slot(self, i: int, episode: int) -> None:
        """Give slot i a new episode (its batch row changes at the next `batch()`)."""
        if check_count(i, "slot", 0) >= self.num_envs:
            raise ValueError(f"slot {i}: there are {self.num_envs} slots (0 .. {self.num_envs - 1})")
        self._start(i, check_count(episode, "an episode index", 0))

    def _start(self, i: int, episode: int) -> None:
        obs, info = self.envs[i].reset(options={"episode": episode})
        self._obs[i], self.infos[i] = obs, info
        self.active[i] = True
        self.episode[i] = episode

    def step(self, actions: Sequence[int], collate: bool = True) -> dict | None:
        """Env actions (B,) for the active slots (0 = STOP, k = node slot k - 1); idle slots ignore theirs.
        A slot whose episode ends goes inactive; its final info (with 'metrics') stays in `infos`.
        -> the batch (None with collate=False: call `batch()` after refilling slots)."""
        if len(actions) != self.num_envs:
            raise ValueError(f"{len(actions)} actions for {self.num_envs} slots: give one per slot (an idle slot's is "
                             "ignored)")
        for i in np.flatnonzero(self.active):
            obs, _, term, trunc, info = self.envs[i].step(int(actions[i]))
            self._obs[i], self.infos[i] = obs, info
            if term or trunc:
                self.active[i] = False
        return self.batch() if collate else None

    def stop(self, i: int) -> None:
        """End slot i's episode where it is (DUET ends training rollouts at the goal)."""
        if self.active[i]:
            obs, _, _, _, info = self.envs[i].step(0)
            self._obs[i], self.infos[i] = obs, info
            self.active[i] = False

    # ---- the batch --------------------------------------------------------------------
    def batch(self) -> dict:
        rows = [i for i in range(self.num_envs) if self._obs[i] is not None]
        if not rows:
            raise RuntimeError("call reset() before batch()")
        B = self.num_envs
        obs0 = self._obs[rows[0]]
        nc = max(1, max(int(self._obs[i]["candidates"]["mask"].sum()) for i in rows))
        nv = max(len(self.envs[i].nodes) for i in rows)
        nl = max(1, max(int(np.count_nonzero(self._obs[i]["instruction_tokens"])) for i in rows))
        out = {
            "active": self.active.copy(),
            "current": np.zeros(B, np.int64), "position": np.zeros((B, 3), np.float32), "heading": np.zeros(B, np.float32),
            "cand_node": np.full((B, nc), -1, np.int64), "cand_pos": np.zeros((B, nc, 3), np.float32),
            "cand_mask": np.zeros((B, nc), bool),
            "node_pos": np.zeros((B, nv, 3), np.float32), "node_visited": np.zeros((B, nv), bool),
            "node_mask": np.zeros((B, nv), bool),
            "node_dist": np.zeros((B, nv), np.float32), "node_hops": np.zeros((B, nv), np.float32),
            "travelled": np.zeros(B, np.float32),
            "tokens": np.zeros((B, nl), np.int64), "instruction": [""] * B, "teacher": np.full(B, -1, np.int64),
        }
        if self.pair_walks:
            out["node_pair_dist"] = np.zeros((B, nv, nv), np.float32)
        feats = "features" in obs0
        if feats:
            out["features"] = np.zeros((B, *obs0["features"].shape), np.float32)
        if "rgb" in obs0:
            for k in ("rgb", "depth", "intrinsic_cv", "extrinsic_cv"):
                out[k] = np.zeros((B, *obs0[k].shape), obs0[k].dtype)
        objects = "objects" in obs0
        if objects:
            nk = max(1, max(int(self._obs[i]["objects"]["mask"].sum()) for i in rows))
            out.update({"obj_id": np.full((B, nk), -1, np.int64), "obj_box": np.zeros((B, nk, 7), np.float32),
                        "obj_mask": np.zeros((B, nk), bool), "obj_target": np.full(B, -1, np.int64)})
        for i in rows:
            o, env = self._obs[i], self.envs[i]
            out["current"][i] = env.node_index[env.cur]
            out["position"][i] = o["position"]
            out["heading"][i] = o["heading"][0]
            c = o["candidates"]
            k = int(c["mask"].sum())
            out["cand_node"][i, :k] = c["node"][:k]
            out["cand_pos"][i, :k] = c["position"][:k]
            out["cand_mask"][i, :k] = True
            n = len(env.nodes)
            out["node_pos"][i, :n] = o["nodes"]["position"][:n]
            out["node_visited"][i, :n] = o["nodes"]["visited"][:n].astype(bool)
            out["node_mask"][i, :n] = True
            out["node_dist"][i, :n], out["node_hops"][i, :n] = observed_walks(env)
            out["travelled"][i] = env.walked
            if self.pair_walks:
                out["node_pair_dist"][i, :n, :n] = pair_walks(env)
            t = o["instruction_tokens"]
            out["tokens"][i, : min(nl, len(t))] = t[:nl]
            out["instruction"][i] = o["instruction"]
            if self.active[i]:
                out["teacher"][i] = teacher_node(env, self.exclude_visited, self.teacher)
            if feats:
                out["features"][i] = o["features"]
            if "rgb" in out:
                for key in ("rgb", "depth", "intrinsic_cv", "extrinsic_cv"):
                    out[key][i] = o[key]
            if objects:
                ob = o["objects"]
                k = int(ob["mask"].sum())
                out["obj_id"][i, :k] = ob["id"][:k]
                out["obj_box"][i, :k] = ob["box"][:k]
                out["obj_mask"][i, :k] = True
                target = getattr(env.ep, "obj_id", None)
                if target is not None:
                    hit = np.flatnonzero(ob["id"][:k] == int(target))
                    if len(hit):
                        out["obj_target"][i] = hit[0]
        return out

    def close(self) -> None:
        for e in self.envs:
            e.close()
