"""Closed-loop evaluation of the VER agent: B episodes run together, a finished slot takes the next
episode, results in the R2R results format (REVERIE adds `pred_objid`).

The end rule (`end_rule`): "duet", as DUET's rollout ends every episode (r2r/agent.py: on STOP and at the
step limit alike), goes at the end to the visited node with the highest STOP probability recorded there, which
may be an earlier node (in the masked action space a visited node is no target, so this is the only way back
to a goal passed before: 18% of R4R val_unseen references end at a node they visited earlier). "limit" does
so only when the step limit comes before a STOP (this project's rule before 2026-12-21). REVERIE: the object
grounded (argmax p_o) at the node where the episode ends is `pred_objid`.
"""
from __future__ import annotations

import numpy as np
import torch

from ver_sim.evaluation import trajectory_entries
from ver_sim.progress import progress

from .navigation import autocast


END_RULES = ("limit", "duet")


def end_rule(choice: str, current: str, stop_scores: dict[str, float], steps: int, max_steps: int,
             rule: str = "limit") -> str:
    """The node to go to: `choice`, except where the episode ends now: "limit", the last action of an
    episode that did not stop; "duet", that and a STOP. There it goes to the visited node with the best STOP
    score (that may be the current one: STOP)."""
    if rule not in END_RULES:
        raise ValueError(f"end rule must be one of {END_RULES}, got {rule!r}")
    ends = steps >= max_steps - 1 or (rule == "duet" and choice == current)
    if ends and stop_scores and (choice != current or rule == "duet"):
        return max(stop_scores, key=stop_scores.get)
    return choice


class ClosedLoopVER:
    """The trained agent over a VectorVLNEnv. `run()` -> results; `traces` (with trace=True): per
    episode, per step the viewpoint, the node table, p_hat over it, p3d averaged over z, the visited
    nodes, the observed edges and the choice (the viewer's episode playback)."""

    def __init__(self, agent, venv, trace: bool = False, amp: bool = False, end: str = "limit"):
        if end not in END_RULES:
            raise ValueError(f"end rule must be one of {END_RULES}, got {end!r}")
        self.agent, self.venv, self.amp, self.end = agent.eval(), venv, amp, end
        self.traces: dict[str, list[dict]] | None = {} if trace else None
        self.decisions = 0                     # agent steps of running episodes (the throughput benchmark's unit)

    @torch.no_grad()
    def run(self, limit: int | None = None, desc: str = "episodes") -> list[dict]:
        venv, agent = self.venv, self.agent
        n = len(venv.episodes) if limit is None else min(limit, len(venv.episodes))
        todo = iter(range(n))
        first = [e for _, e in zip(range(venv.num_envs), todo)]
        obs = agent.inputs(venv.reset(first))
        with autocast(agent.device, self.amp):
            state = agent.start(obs)
        B = venv.num_envs
        stop_scores: list[dict[str, float]] = [{} for _ in range(B)]
        objects: list[dict[str, str]] = [{} for _ in range(B)]
        pred_obj: list[str | None] = [None] * B
        finish = np.zeros(B, bool)      # "duet": a STOP went back to an earlier node; the episode stops there next
        results: dict[int, dict] = {}
        bar = progress(total=n, desc=desc, unit="ep")
        for i in range(B):
            self._trace_start(i)
        while venv.active.any():
            with autocast(agent.device, self.amp):
                d = agent.step(state, obs)
            p = d["p_hat"].float()
            choice = p.argmax(1).cpu().numpy()
            cur_slot = obs["current"].cpu().numpy()
            stop_p = p.gather(1, obs["current"][:, None])[:, 0].cpu().numpy()
            obj = None if d["obj_logits"] is None else d["obj_logits"].argmax(1).cpu().numpy()
            heat = None
            if self.traces is not None and d["state_logits"] is not None:
                lg = d["state_logits"].float()
                heat = lg.flatten(1).softmax(-1).view_as(lg).mean(1).cpu().numpy()
            p_np = p.cpu().numpy() if self.traces is not None else None
            actions = np.zeros(B, np.int64)
            self.decisions += int((venv.active & ~finish).sum())
            for i in np.flatnonzero(venv.active):
                env = venv.envs[i]
                cur = env.cur
                if finish[i]:            # the move back is done: STOP, nothing new decided here
                    continue
                stop_scores[i][cur] = max(stop_scores[i].get(cur, 0.0), float(stop_p[i]))
                if obj is not None and bool(obs["obj_mask"][i].any()):
                    objects[i][cur] = str(int(obs["obj_id"][i, obj[i]]))
                node = end_rule(env.nodes[choice[i]], cur, stop_scores[i], env.steps, env.max_steps, self.end)
                pred_obj[i] = objects[i].get(node)
                actions[i] = 0 if node == cur else env.node_index[node] + 1
                finish[i] = env.nodes[choice[i]] == cur and node != cur
                if self.traces is not None:
                    self.traces[env.ep.instr_id].append({
                        "viewpoint": cur, "nodes": list(env.nodes),
                        "p_hat": [round(float(x), 5) for x in p_np[i, :len(env.nodes)]],
                        "p3d_mean_z": None if heat is None else np.round(heat[i], 6).tolist(),
                        "visited": sorted(env.visited), "edges": sorted(sorted(e) for e in env.seen.edges),
                        "choice": node})
            was = venv.active.copy()
            venv.step(actions, collate=False)
            restarted = np.zeros(B, bool)
            for i in np.flatnonzero(was & ~venv.active):
                env = venv.envs[i]
                entry = {"instr_id": env.ep.instr_id, "trajectory": trajectory_entries(env.g, env.path())}
                if env.dataset == "reverie":
                    entry["pred_objid"] = pred_obj[i]
                results[int(venv.episode[i])] = entry
                bar.update(1)
                nxt = next(todo, None)
                if nxt is not None:
                    venv.reset_slot(i, nxt)
                    stop_scores[i], objects[i], pred_obj[i] = {}, {}, None
                    finish[i] = False
                    restarted[i] = True
                    self._trace_start(i)
            obs = agent.inputs(venv.batch())
            if restarted.any():
                with autocast(agent.device, self.amp):
                    agent.restart_rows(state, obs, torch.as_tensor(restarted, device=agent.device))
        bar.close()
        return [results[k] for k in sorted(results)]

    def _trace_start(self, i: int) -> None:
        if self.traces is not None and self.venv.active[i]:
            self.traces[self.venv.envs[i].ep.instr_id] = []


WEIGHTS = ("auto", "raw", "ema")


def checkpoint_weights(ck: dict, path, weights: str = "auto") -> tuple[dict, str]:
    """The state dict a navigation checkpoint offers -> (state, 'raw' or 'ema'). auto: the weight EMA where
    training kept one (`train_nav.py --ema`), else the trained weights; ema where there is none is an error."""
    from . import checkpoint

    if weights not in WEIGHTS:
        raise ValueError(f"weights must be one of {WEIGHTS}, got {weights!r}")
    ema = ck.get("model_ema")
    if weights == "ema" and not isinstance(ema, dict):
        raise checkpoint.CheckpointError(f"{path}: no weight EMA in the checkpoint (model_ema); it was trained "
                                         "without --ema: give --weights raw (or auto)")
    if weights == "raw" or not isinstance(ema, dict):
        return ck["model"], "raw"
    return ema, "ema"


def load_agent(path, device=None, zero_visual: bool = False, weights: str = "auto"):
    """A VERAgent from a navigation checkpoint -> (agent, the checkpoint's vocabulary words or None, ck).
    weights: auto (the weight EMA where the checkpoint has one), raw or ema; ck["weights"] says which."""
    from ..agent import AgentConfig, VERAgent
    from . import checkpoint

    ck = checkpoint.load(path, "navigation")
    state, ck["weights"] = checkpoint_weights(ck, path, weights)
    conf = ck.get("config", {}).get("agent")
    if not isinstance(conf, dict):
        raise checkpoint.CheckpointError(f"{path}: no agent config in the checkpoint (config.agent); it was not "
                                         "written by scripts/train_nav.py: train again")
    try:
        cfg = AgentConfig(**conf)
    except TypeError as e:
        raise checkpoint.CheckpointError(f"{path}: config.agent does not fit this version's AgentConfig ({e}); "
                                         "train again with this version") from None
    if zero_visual:
        cfg.zero_visual = True
    agent = VERAgent(cfg)
    try:
        agent.load_state_dict(state)
    except RuntimeError as e:
        raise checkpoint.CheckpointError(f"{path}: the weights do not fit the agent config ({str(e)[:200]}); "
                                         "train again with this version") from None
    if device is not None:
        agent.to(device)
    return agent, ck["config"].get("vocab"), ck
