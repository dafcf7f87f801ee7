"""The closed-loop VLN environment: a gymnasium env over navigation graphs, with DUET's action space.

    env = gymnasium.make("VER/VLN-v0", data=DIR, dataset="r2r", split="val_unseen", obs_mode="rgbd")

Episodes come from DIR/R2R|REVERIE|R4R/<...>_<split>.json, scenes from DIR/v1/scans and
DIR/connectivity (the real layout). At each step the agent is at a viewpoint and sees:
- `rgbd`: the rig's views (`rgb` uint8 [V,H,W,3], `depth` float32 [V,H,W]) and their camera
  matrices (`intrinsic_cv`, `extrinsic_cv`, `cam2world_gl`), of the segmentation mesh's colours or, with
  `mesh="textured"`, of the scan's textured matterport_mesh/; `features`: the viewpoint's row of an
  HDF5 feature cache (`features` float32, the exported VER of the frozen encoder); `graph`: no pictures
  (for agents that need none, such as the baselines).
- its `position` and `heading`; the `candidates` (its neighbours: node index, position in the volume
  frame, relative heading, elevation, distance, padded with a mask); the observed-node table `nodes`
  (every viewpoint visited or seen as a neighbour, in the order first observed) and `action_mask`;
  the `instruction` (text) and its `instruction_tokens`. REVERIE adds `objects`: the candidate objects
  visible from the viewpoint (BBoxes.json), their `id` (objId), `box` [cx, cy, cz, dx, dy, dz, yaw] in
  the volume frame (from the .house oriented boxes) and `mask`, for object grounding.
Action: 0 = STOP, k >= 1 = go to `nodes[k - 1]`, any observed node but the current one. A jump travels
the shortest path over the graph the agent has observed, as DUET executes it; the trajectory and TL
count every edge. An action the agent may not take raises `InvalidAction`. `action_space.sample()`
with no mask returns STOP, the one action legal in every state (gymnasium's check_env samples before a
reset); sample a legal move with `action_space.sample(mask=obs["action_mask"])`.
Episodes end at STOP (terminated) or after `max_steps` actions (truncated; 15 as DUET); a step after
the end is an error (reset first), and so is an action that is not an integer.
Reward: the decrease of the shortest-path distance to the goal (metres).
"""
from __future__ import annotations

import string
from pathlib import Path

import gymnasium as gym
import networkx as nx
import numpy as np
from gymnasium import spaces

from . import geometry
from .episodes import Episode, dataset_file, load_bboxes, load_split
from .episodes.instructions import Vocab, tokenize
from .graph import NavGraph
from .metrics import score_r2r, score_reverie
from .scene.connectivity import connectivity_path


class InvalidAction(ValueError):
    """An action the agent may not take in this state."""


class _StopDefaultDiscrete(spaces.Discrete):
    """Discrete whose unmasked sample is STOP (legal in every state); masked sampling as gymnasium's."""

    def sample(self, mask=None, probability=None):
        if mask is None and probability is None:
            return np.int64(0)
        return super().sample(mask=mask, probability=probability)


_TEXT_CHARS = string.ascii_letters + string.digits + string.punctuation + " "


RESET_OPTIONS = ("episode",)      # reset(options=...): the keys VLNEnv reads


def check_count(value, name: str, minimum: int = 1) -> int:
    """`value` as a count of at least `minimum`: an integer (not a bool, not 2.5), else a ValueError naming it."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer of {minimum} or more, got {value!r}")
    return int(value)


class VLNEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, data: str | Path, dataset: str = "r2r", split: str = "val_unseen", obs_mode: str = "rgbd",
                 rig=None, features: str | Path | None = None, max_steps: int = 15, max_nodes: int = 100,
                 max_candidates: int = 16, max_instruction_tokens: int | None = None, vocab: str | Path | Vocab | None = None,
                 episodes: list[Episode] | None = None, max_objects: int = 32, mesh: str = "segmentation"):
        from .render import MESH_SOURCES, CameraRig

        if obs_mode not in ("rgbd", "features", "graph"):
            raise ValueError(f"obs_mode must be 'rgbd', 'features' or 'graph', got {obs_mode!r}")
        if mesh not in MESH_SOURCES:
            raise ValueError(f"mesh must be one of {MESH_SOURCES} (what rgbd pictures show), got {mesh!r}")
        self.mesh = mesh
        self.root, self.dataset, self.split, self.obs_mode = Path(data), dataset, split, obs_mode
        self.episodes = episodes if episodes is not None else load_split(self.root, dataset, split)
        self._episodes_source = (f"{dataset} {split} episodes (given)" if episodes is not None
                                 else str(dataset_file(self.root, dataset, split)))
        if not self.episodes:
            raise ValueError(f"{self.root}: split {split!r} of {dataset!r} has no episodes")
        self.max_steps, self.max_nodes, self.max_candidates = (check_count(max_steps, "max_steps"),
                                                               check_count(max_nodes, "max_nodes"),
                                                               check_count(max_candidates, "max_candidates"))
        if max_instruction_tokens is not None:
            check_count(max_instruction_tokens, "max_instruction_tokens")
        self.max_tokens = self._token_budget(max_instruction_tokens)
        self.max_objects = check_count(max_objects, "max_objects")
        self._object_boxes: dict[str, dict[int, np.ndarray]] = {}
        self.rig = rig if rig is not None else CameraRig()
        if isinstance(vocab, Vocab):                 # e.g. the vocabulary a checkpoint carries
            self.vocab = vocab
        else:
            vocab = Path(vocab) if vocab else self.root / "R2R" / "vocab.txt"
            self.vocab = Vocab.load(vocab) if vocab.exists() else self._train_vocab(vocab)
        self.bboxes = load_bboxes(self.root / "REVERIE" / "BBoxes.json") if dataset == "reverie" else None
        self._graphs: dict[str, NavGraph] = {}
        self._renderer = None
        self._features = None
        if obs_mode == "features":
            if features is None:
                raise ValueError("obs_mode='features' needs features=<folder of <scan>.h5 files or one .h5 file>")
            from .dataset import FeatureCache

            self._features = FeatureCache(features)
        self._next = 0
        self._checked: set[int] = set()
        self.ep: Episode | None = None
        self.ended = False
        self._build_spaces()

    def _token_budget(self, limit: int | None) -> int:
        """The length of `instruction_tokens`: the longest instruction of the episodes (None), or `limit`,
        which no instruction may exceed. Truncating would cut off the end of an instruction, where R2R and
        R4R name the goal (R4R's joined instructions are about twice R2R's), without a word."""
        lengths = [len(tokenize(ep.instruction)) for ep in self.episodes]
        k = int(np.argmax(lengths))
        longest, which = lengths[k], self.episodes[k]
        if limit is None:
            return max(1, longest)
        if longest > limit:
            raise ValueError(f"{self._episodes_source}: the instruction of episode {which.instr_id} has {longest} "
                             f"tokens, more than max_instruction_tokens={limit}; raise the limit (or leave it None: "
                             f"the longest instruction)")
        return limit

    def _train_vocab(self, missing: Path) -> Vocab:
        """No vocabulary file (real R2R data): the words of the training instructions, built in memory."""
        import warnings

        texts = []
        from .episodes import dataset_file

        for d in ("r2r", "reverie"):
            if dataset_file(self.root, d, "train").exists():
                texts += [e.instruction for e in load_split(self.root, d, "train")]
        warnings.warn(f"{missing}: no vocabulary file; using the {len(texts)} training instructions' words "
                      f"(save one with ver_sim.episodes.instructions.Vocab.build(...).save(path) to fix it)", stacklevel=3)
        return Vocab.build(texts)

    # ---- spaces -----------------------------------------------------------------------
    def _build_spaces(self):
        f32 = np.float32
        box = lambda shape, lo=-np.inf, hi=np.inf, dt=f32: spaces.Box(lo, hi, shape, dt)   # noqa: E731
        v, h, w = self.rig.n_views, self.rig.height, self.rig.width
        n, c = self.max_nodes, self.max_candidates
        obs = {
            "position": box((3,)), "heading": box((1,)),
            "candidates": spaces.Dict({
                "node": box((c,), -1, n - 1, np.int64), "position": box((c, 3)), "heading": box((c,)),
                "elevation": box((c,)), "distance": box((c,), 0), "mask": box((c,), 0, 1, np.int8)}),
            "nodes": spaces.Dict({"position": box((n, 3)), "visited": box((n,), 0, 1, np.int8),
                                  "mask": box((n,), 0, 1, np.int8)}),
            "action_mask": box((n + 1,), 0, 1, np.int8),
            "instruction": spaces.Text(max_length=4000, min_length=0, charset=_TEXT_CHARS),
            "instruction_tokens": box((self.max_tokens,), 0, np.iinfo(np.int64).max, np.int64),
        }
        if self.obs_mode == "rgbd":
            obs.update({"rgb": box((v, h, w, 3), 0, 255, np.uint8), "depth": box((v, h, w), 0),
                        "intrinsic_cv": box((v, 3, 3)), "extrinsic_cv": box((v, 3, 4)), "cam2world_gl": box((v, 4, 4))})
        elif self.obs_mode == "features":
            obs["features"] = box(self._features.shape)
        if self.dataset == "reverie":
            k = self.max_objects
            obs["objects"] = spaces.Dict({"id": box((k,), -1, np.iinfo(np.int64).max, np.int64), "box": box((k, 7)),
                                          "mask": box((k,), 0, 1, np.int8)})
        self.observation_space = spaces.Dict(obs)
        self.action_space = _StopDefaultDiscrete(n + 1)

    # ---- scenes -----------------------------------------------------------------------
    def graph(self, scan: str) -> NavGraph:
        if scan not in self._graphs:
            self._graphs[scan] = NavGraph.from_file(connectivity_path(self.root, scan), scan)
        return self._graphs[scan]

    def object_boxes(self, scan: str) -> dict[int, np.ndarray]:
        """World-frame boxes [7] of the scan's objects, by .house index (the REVERIE objId)."""
        if scan not in self._object_boxes:
            from .scene.house import read_house

            house = read_house(self.root / "v1" / "scans" / scan / "house_segmentations" / f"{scan}.house")
            self._object_boxes[scan] = {o.index: geometry.box_from_obb(o.centre, o.axes, o.radii)
                                        for o in house.objects if np.all(o.radii > 0)}
        return self._object_boxes[scan]

    def _objects(self, vid: str, pos: np.ndarray) -> dict[str, np.ndarray]:
        k = self.max_objects
        out = {"id": np.full(k, -1, np.int64), "box": np.zeros((k, 7), np.float32), "mask": np.zeros(k, np.int8)}
        boxes = self.object_boxes(self.ep.scan)
        seen = sorted((int(i) for i in self.bboxes.get(f"{self.ep.scan}_{vid}", {}) if int(i) in boxes))
        for j, oid in enumerate(seen[:k]):
            b = boxes[oid].copy()
            b[:3] -= pos
            out["id"][j], out["box"][j], out["mask"][j] = oid, b, 1
        return out

    def _views(self, vid: str) -> dict[str, np.ndarray]:
        from .render import Renderer
        from .scene.scan import Scan

        if self._renderer is None or self._renderer.scan.id != self.ep.scan:
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = Renderer(Scan.load(self.root, self.ep.scan), self.rig, mesh=self.mesh)
        return self._renderer.render(vid)

    # ---- episode state ----------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        """options: {"episode": index or instr_id} picks an episode; otherwise the next in order. Another key, or an
        episode that is neither an integer index nor an instr_id string (True is no index), is a ValueError."""
        super().reset(seed=seed)
        opt = {} if options is None else options
        if not isinstance(opt, dict):
            raise ValueError(f"reset(options=...) takes a dict such as {{'episode': 3}}, got {opt!r}")
        unknown = sorted(map(repr, set(opt) - set(RESET_OPTIONS)))
        if unknown:
            raise ValueError(f"reset(options=...): unknown key {', '.join(unknown)}; the keys VLNEnv reads: "
                             f"{', '.join(map(repr, RESET_OPTIONS))} (an episode index or instr_id)")
        if "episode" in opt:
            e = opt["episode"]
            if isinstance(e, (bool, np.bool_)) or not isinstance(e, (int, np.integer, str)):
                raise ValueError(f"reset(options=...): episode {e!r} is neither an episode index (an integer) nor "
                                 f"an instr_id (a string)")
            idx = e if isinstance(e, (int, np.integer)) else next(
                (i for i, x in enumerate(self.episodes) if x.instr_id == e), None)
            if idx is None or not 0 <= idx < len(self.episodes):
                raise ValueError(f"no episode {e!r} in {self.dataset} {self.split} ({len(self.episodes)} episodes)")
        elif seed is not None:
            idx = int(seed) % len(self.episodes)
        else:
            idx = self._next
        self._next = (idx + 1) % len(self.episodes)
        self.ep = self.episodes[idx]
        g = self.graph(self.ep.scan)
        if idx not in self._checked:       # on the graph, along its edges, goal reachable (else a SceneFormatError)
            from .evaluation import check_episodes

            check_episodes([self.ep], {self.ep.scan: g}, self._episodes_source, first_index=idx)
            self._checked.add(idx)
        self.g = g
        self.cur = self.ep.start
        self.heading = float(self.ep.heading)
        self.steps = 0
        self.ended = False
        self.nodes: list[str] = []
        self.node_index: dict[str, int] = {}
        self.visited: set[str] = set()
        self.seen = nx.Graph()
        self.trajectory = [[self.cur]]            # DUET: one sub-list per action
        self.walked = 0.0                         # metres along the trajectory so far (its TL at the end)
        # the instruction's observation is the episode's: made once, not at every step (bench_nav)
        self._instruction = "".join(ch for ch in self.ep.instruction if ch in _TEXT_CHARS)[:4000]
        self._tokens = self.vocab.encode(self.ep.instruction, self.max_tokens)
        self._visit(self.cur)
        return self._obs(), self._info()

    def _observe(self, vid: str):
        if vid not in self.node_index:
            if len(self.nodes) >= self.max_nodes:
                raise RuntimeError(f"more than max_nodes={self.max_nodes} observed viewpoints: raise max_nodes")
            self.node_index[vid] = len(self.nodes)
            self.nodes.append(vid)

    def _visit(self, vid: str):
        self.visited.add(vid)
        self._observe(vid)
        for nb in self.g.graph.neighbors(vid):
            self._observe(nb)
            self.seen.add_edge(vid, nb, weight=self.g.graph.edges[vid, nb]["weight"])

    def legal_actions(self) -> np.ndarray:
        m = np.zeros(self.max_nodes + 1, dtype=np.int8)
        m[0] = 1
        for i, v in enumerate(self.nodes):
            if v != self.cur:
                m[i + 1] = 1
        return m

    def step(self, action):
        if self.ep is None:
            raise RuntimeError("call reset() before step()")
        if self.ended:
            raise RuntimeError(f"episode {self.ep.instr_id} has ended (STOP or the step limit): call reset()")
        try:
            a = int(action)
            exact = float(action) == a
        except (TypeError, ValueError):
            exact = False
        if not exact or isinstance(action, bool):
            raise InvalidAction(f"action {action!r} is not an integer: 0 (STOP) or 1..{len(self.nodes)} (see obs['action_mask'])")
        d_before = self.g.distance(self.cur, self.ep.goal)
        if a == 0:
            self.ended = True
            return self._obs(), 0.0, True, False, self._info(final=True)
        if not 1 <= a <= len(self.nodes) or self.nodes[a - 1] == self.cur:
            what = "the current viewpoint" if 1 <= a <= len(self.nodes) else f"no observed node (there are {len(self.nodes)})"
            raise InvalidAction(f"action {a} names {what}: legal actions are 0 (STOP) and 1..{len(self.nodes)} "
                                f"except {self.node_index[self.cur] + 1} (see obs['action_mask'])")
        target = self.nodes[a - 1]
        route = nx.shortest_path(self.seen, self.cur, target, weight="weight")   # over the observed graph
        prev = self.g.position(route[-2])
        self.heading = float(geometry.direction_to_heading(self.g.position(target) - prev))
        self.trajectory.append(route[1:])
        self.walked += self.g.path_length(route)
        self.cur = target
        self._visit(target)
        self.steps += 1
        reward = float(d_before - self.g.distance(self.cur, self.ep.goal))
        truncated = self.steps >= self.max_steps
        self.ended = truncated
        return self._obs(), reward, False, truncated, self._info(final=truncated)

    # ---- observations -----------------------------------------------------------------
    def _obs(self) -> dict:
        g, cur = self.g, self.cur
        pos = g.position(cur)
        n, c = self.max_nodes, self.max_candidates
        cand = {"node": np.full(c, -1, np.int64), "position": np.zeros((c, 3), np.float32),
                "heading": np.zeros(c, np.float32), "elevation": np.zeros(c, np.float32),
                "distance": np.zeros(c, np.float32), "mask": np.zeros(c, np.int8)}
        for k, nb in enumerate(sorted(g.neighbours(cur, self.heading), key=lambda x: x.rel_heading)[:c]):
            cand["node"][k] = self.node_index[nb.viewpoint]
            cand["position"][k] = nb.position - pos
            cand["heading"][k], cand["elevation"][k], cand["distance"][k] = nb.rel_heading, nb.rel_elevation, nb.distance
            cand["mask"][k] = 1
        nodes = {"position": np.zeros((n, 3), np.float32), "visited": np.zeros(n, np.int8), "mask": np.zeros(n, np.int8)}
        for i, v in enumerate(self.nodes):
            nodes["position"][i] = g.position(v)
            nodes["visited"][i] = v in self.visited
            nodes["mask"][i] = 1
        obs = {
            "position": pos.astype(np.float32), "heading": np.array([self.heading], np.float32),
            "candidates": cand, "nodes": nodes, "action_mask": self.legal_actions(),
            "instruction": self._instruction, "instruction_tokens": self._tokens.copy(),
        }
        if self.obs_mode == "rgbd":
            v = self._views(cur)
            obs.update({"rgb": v["rgb"], "depth": v["depth"], "intrinsic_cv": v["intrinsic_cv"].astype(np.float32),
                        "extrinsic_cv": v["extrinsic_cv"].astype(np.float32),
                        "cam2world_gl": v["cam2world_gl"].astype(np.float32)})
        elif self.obs_mode == "features":
            obs["features"] = self._features.get(self.ep.scan, cur).copy()     # the cache keeps its own
        if self.dataset == "reverie":
            obs["objects"] = self._objects(cur, pos)
        return obs

    def path(self) -> list[str]:
        """The flattened trajectory (every viewpoint passed, start first)."""
        return [v for sub in self.trajectory for v in sub]

    def _info(self, final: bool = False) -> dict:
        info = {"instr_id": self.ep.instr_id, "scan": self.ep.scan, "viewpoint": self.cur,
                "node_ids": list(self.nodes), "steps": self.steps,
                "distance_to_goal": float(self.g.distance(self.cur, self.ep.goal))}
        if final and len(self.ep.path) > 1:
            D = self.g.distances
            if self.dataset == "reverie" and self.ep.obj_id is not None:
                from .episodes import goal_viewpoints

                info["metrics"] = score_reverie(D, self.path(), self.ep.path,
                                                goal_viewpoints(self.bboxes, self.ep.scan, self.ep.obj_id), None, self.ep.obj_id)
            else:
                info["metrics"] = score_r2r(D, self.path(), self.ep.path)
        return info

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

