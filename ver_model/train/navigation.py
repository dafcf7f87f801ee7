"""Navigation training: offline pretraining (§3.5: MLM, SAP and, for REVERIE, OG, one task per
mini-batch at equal ratios) and finetuning in closed loop with DAgger over the env's `features` mode
(supplementary `equ:finetune1`: 0.25 L_tf + L_sf + L_OG, teacher and student forcing alternated in
every batch).

Pretraining samples instruction-path pairs offline (the benchmark's ground-truth paths) and runs the
agent along the path: SAP is the action loss at every step of that path (the ground-truth history is
the memory), MLM masks 15% of the words and predicts them from the text outputs of the global MLT
over [E; G] at the end of the path, OG is the object-grounding cross-entropy at the path's last
viewpoint (where the target object is visible).

The teacher action is the next viewpoint on the shortest path from where the agent is to the goal
(STOP at the goal). Per step the loss is the NLL of the fused action p_hat (Eq. 9) at the teacher
node, the cross-entropy of the global p_g (§3.5), and CenterNet's focal loss of the volume state
against a Gaussian heatmap (sigma = 3 cells) around the teacher's cell (§3.5).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ..state import centernet_focal, gaussian_heatmap, p3d
from . import checkpoint
from .perception import init_distributed, ranks_in_sync
from .curves import loss_curve_png


def teacher_action(env) -> str:
    cur, goal = env.cur, env.ep.goal
    return cur if cur == goal else env.g.shortest_path(cur, goal)[1]


def grounding_loss(d: dict, target) -> torch.Tensor | None:
    """OG: cross-entropy of p_o at the target objId, when the target is among the candidate objects."""
    if d.get("obj_logits") is None or target is None or int(target) not in d["obj_ids"]:
        return None
    j = d["obj_ids"].index(int(target))
    return torch.nn.functional.cross_entropy(d["obj_logits"][None], torch.tensor([j]))


def rollout(agent, env, episode: int, feedback: str, rng: np.random.Generator, train: bool = True,
            action_loss: bool = True, og: bool = True):
    """One episode. feedback: teacher (follow the teacher), sample (student, sampled), argmax (student, greedy).
    Returns (mean loss or None, the env's flattened path)."""
    obs, info = env.reset(options={"episode": episode})
    ep = agent.start(obs)
    losses = []
    target = getattr(env.ep, "obj_id", None) if og else None
    for _ in range(env.max_steps):
        d = agent.step(ep, obs, info)
        p = d["p_hat"] / d["p_hat"].sum().clamp(min=1e-12)
        if train and target is not None:
            lo = grounding_loss(d, target)
            if lo is not None:
                losses.append(lo)
        if train and action_loss:
            t = teacher_action(env)
            j = d["nodes"].index(t)
            loss = -torch.log(p[j].clamp(min=1e-8))
            if d["p_g"] is not None:
                loss = loss + -torch.log(d["p_g"][0, j].clamp(min=1e-8))
            if d["state_logits"] is not None:
                cell = d["cells"][d["local_ids"].index(t)][None]
                heat = gaussian_heatmap(cell, tuple(d["state_logits"].shape[1:]), sigma=3.0)
                loss = loss + centernet_focal(torch.sigmoid(d["state_logits"]), heat)
            losses.append(loss)
        if feedback == "teacher":
            choice = teacher_action(env)
        elif feedback == "sample":
            q = p.detach().numpy().astype(np.float64)
            choice = d["nodes"][int(rng.choice(len(q), p=q / q.sum()))]
        else:
            choice = d["nodes"][int(torch.argmax(p))]
        if choice == d["current"]:
            break
        obs, _, term, trunc, info = env.step(agent.to_env_action(d, choice, env.node_index))
        if trunc:
            break
    loss = torch.stack(losses).mean() if losses else None
    return loss, env.path()


def mlm_loss(agent, env, episode: int, rng: np.random.Generator, ratio: float = 0.15) -> torch.Tensor:
    """MLM (§3.5): mask `ratio` of the words (at least one), walk the ground-truth path with the masked
    instruction, predict the masked words from the text outputs of the global MLT over [E; G]."""
    obs, info = env.reset(options={"episode": episode})
    ids, _, words = agent.tokens(obs)
    ids = ids.clone()
    pick = rng.random(len(words)) < ratio
    if not pick.any():
        pick[int(rng.integers(len(words)))] = True
    pos = words[torch.as_tensor(np.flatnonzero(pick))]
    labels = ids[0, pos].clone()
    ids[0, pos] = agent.mask_id
    ep = agent.start(obs, ids)
    for _ in range(env.max_steps):
        d = agent.step(ep, obs, info)
        t = teacher_action(env)
        if t == d["current"]:
            break
        obs, _, _, trunc, info = env.step(agent.to_env_action(d, t, env.node_index))
        if trunc:
            break
    return torch.nn.functional.cross_entropy(agent.mlm_logits(ep)[pos], labels)


def pretrain_loss(agent, task: str, env, episode: int, rng: np.random.Generator):
    """One sample of a pretraining task: mlm, sap (the action loss along the ground-truth path) or og."""
    if task == "mlm":
        return mlm_loss(agent, env, episode, rng)
    if task == "sap":
        return rollout(agent, env, episode, "teacher", rng, og=False)[0]
    if task == "og":
        return rollout(agent, env, episode, "teacher", rng, action_loss=False)[0]
    raise ValueError(f"unknown pretraining task {task!r} (mlm, sap, og)")


def _average_gradients(model, world: int) -> None:
    """DistributedDataParallel's reduction (the mean of the ranks' gradients), done by hand because the
    agent steps through `step`, not `forward`; every parameter takes part, unused ones with zeros."""
    for p in model.parameters():
        if p.grad is None:
            p.grad = torch.zeros_like(p)
        torch.distributed.all_reduce(p.grad)
        p.grad /= world


def train_nav(agent, envs: dict, out: str | Path, steps: int, stage: str = "dagger", batch: int = 8,
              lr: float = 1e-4, seed: int = 0, ckpt_every: int = 50, config: dict | None = None,
              tasks: tuple[str, ...] = ("mlm", "sap", "og"), check_sync: bool = False, log=print) -> dict:
    """stage 'pretrain': one task per mini-batch, cycling through `tasks` (equal ratios; og only on
    REVERIE envs); stage 'dagger': 0.25 L_tf + L_sf (+ L_OG on REVERIE) per mini-batch (equ:finetune1).
    envs: {dataset: VLNEnv}; mini-batches cycle through the datasets. Resumes from OUT/checkpoint.pt.
    Under torchrun every rank draws its own episodes and the gradients are averaged."""
    rank, world = init_distributed("gloo")              # the agent's tensors live on the CPU
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    opt = torch.optim.AdamW(agent.parameters(), lr=lr)
    rng = np.random.default_rng([seed, rank])
    torch.manual_seed(seed)
    ck_path = out / "checkpoint.pt"
    step = 0
    if ck_path.exists():
        ck = checkpoint.load(ck_path, "navigation")
        agent.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        step = ck["step"]
        log(f"[train_nav] resumed {stage} from {ck_path} at step {step}")
    names = sorted(envs)
    if stage == "pretrain":
        plan = [(t, d) for t in tasks for d in names if t != "og" or d == "reverie"]
    elif stage == "dagger":
        plan = [("dagger", d) for d in names]
    else:
        raise ValueError(f"stage must be 'pretrain' or 'dagger', got {stage!r}")
    if not plan:
        raise ValueError(f"no pretraining task applies to datasets {names} (tasks {tasks})")
    log_f = open(out / "log.jsonl", "a") if rank == 0 else None
    bar = tqdm(total=steps, initial=step, desc=stage, unit="step", disable=rank != 0)
    t0 = time.time()
    agent.train()
    last = {}
    while step < steps:
        task, dname = plan[step % len(plan)]
        env = envs[dname]
        idx = rng.integers(len(env.episodes), size=batch)
        if task == "dagger":
            l_tf = torch.stack([rollout(agent, env, int(i), "teacher", rng)[0] for i in idx]).mean()
            l_sf = torch.stack([rollout(agent, env, int(i), "sample", rng)[0] for i in idx]).mean()
            loss = 0.25 * l_tf + l_sf                                    # equ:finetune1 (L_OG inside both)
            parts = {"tf": float(l_tf.detach()), "sf": float(l_sf.detach())}
        else:
            got = [pretrain_loss(agent, task, env, int(i), rng) for i in idx]
            got = [g for g in got if g is not None]
            loss = torch.stack(got).mean() if got else sum(p.sum() * 0 for p in agent.parameters())
            parts = {task: float(loss.detach())}
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if world > 1:
            _average_gradients(agent, world)
        torch.nn.utils.clip_grad_norm_(agent.parameters(), 10.0)
        opt.step()
        step += 1
        last = {"step": step, "stage": stage, "task": task, "dataset": dname, "total": float(loss.detach()), **parts,
                "time_s": time.time() - t0, "world_size": world}
        if world > 1 and check_sync:
            last["ranks_in_sync"] = ranks_in_sync(agent)
            if not last["ranks_in_sync"]:
                raise RuntimeError(f"rank {rank}: weights differ between ranks after step {step}")
        if log_f:
            log_f.write(json.dumps(last) + "\n")
            log_f.flush()
        bar.update(1)
        bar.set_postfix(loss=f"{last['total']:.3f}", task=task)
        if rank == 0 and (step % ckpt_every == 0 or step == steps):
            checkpoint.save(ck_path, kind="navigation", config=config or {}, model=agent.state_dict(),
                            optimizer=opt.state_dict(), step=step)
    bar.close()
    if rank == 0:
        log_f.close()
        checkpoint.save(ck_path, kind="navigation", config=config or {}, model=agent.state_dict(),
                        optimizer=opt.state_dict(), step=step)
        loss_curve_png(out / "log.jsonl", out / "loss_curve.png")
    return last


def train_dagger(agent, env, out: str | Path, steps: int, batch: int = 8, lr: float = 1e-4, seed: int = 0,
                 ckpt_every: int = 50, config: dict | None = None, log=print) -> dict:
    """DAgger on one env (see train_nav)."""
    return train_nav(agent, {env.dataset: env}, out, steps, "dagger", batch, lr, seed, ckpt_every, config, log=log)


class ClosedLoopVER:
    """The trained agent behind the evaluation interface (reset/act) of ver_sim.evaluation.

    As DUET, when the step limit comes before a STOP, the last action goes to the visited node with
    the highest stop probability seen there (the episode then ends at that node)."""

    def __init__(self, agent, env, trace: bool = False):
        self.agent, self.env = agent.eval(), env
        self.traces: dict[str, list[dict]] | None = {} if trace else None

    def reset(self, obs, info):
        with torch.no_grad():
            self.ep = self.agent.start(obs)
        if self.traces is not None:
            self.traces[info["instr_id"]] = []
        self.stop_scores: dict[str, float] = {}
        self.objects: dict[str, str] = {}          # REVERIE: the grounded objId at each visited node
        self.pred_objid = None

    @torch.no_grad()
    def act(self, obs, info) -> int:
        d = self.agent.step(self.ep, obs, info)
        cur = d["current"]
        p = d["p_hat"] / d["p_hat"].sum().clamp(min=1e-12)
        stop_p = float(p[d["nodes"].index(cur)])
        self.stop_scores[cur] = max(self.stop_scores.get(cur, 0.0), stop_p)
        if d["obj_logits"] is not None:
            self.objects[cur] = str(d["obj_ids"][int(torch.argmax(d["obj_logits"]))])
        choice = d["nodes"][int(torch.argmax(p))]
        if choice != cur and self.env.steps >= self.env.max_steps - 1:
            choice = max(self.stop_scores, key=self.stop_scores.get)
        self.pred_objid = self.objects.get(choice)                 # the object grounded where the episode ends
        if self.traces is not None:                                # for the viewer's episode playback
            mem = self.ep["memory"]
            ph = None if d.get("state_logits") is None else p3d(d["state_logits"])[0].mean(0)
            self.traces[info["instr_id"]].append({
                "viewpoint": cur, "nodes": list(d["nodes"]), "p_hat": [round(float(x), 5) for x in p],
                "p3d_mean_z": None if ph is None else np.round(ph.numpy(), 6).tolist(),
                "visited": sorted(mem.visited), "edges": sorted(mem.edges), "choice": choice})
        return self.agent.to_env_action(d, choice, self.env.node_index)
