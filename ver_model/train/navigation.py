"""Navigation training in closed loop: DAgger over the env's `features` mode (supplementary
`equ:finetune1`: 0.25 L_tf + L_sf, teacher forcing and student forcing alternated in every batch).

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

from ..state import centernet_focal, gaussian_heatmap
from . import checkpoint
from .curves import loss_curve_png


def teacher_action(env) -> str:
    cur, goal = env.cur, env.ep.goal
    return cur if cur == goal else env.g.shortest_path(cur, goal)[1]


def rollout(agent, env, episode: int, feedback: str, rng: np.random.Generator, train: bool = True):
    """One episode. feedback: teacher (follow the teacher), sample (student, sampled), argmax (student, greedy).
    Returns (mean loss or None, the env's flattened path)."""
    obs, info = env.reset(options={"episode": episode})
    ep = agent.start(obs)
    losses = []
    for _ in range(env.max_steps):
        d = agent.step(ep, obs, info)
        p = d["p_hat"] / d["p_hat"].sum().clamp(min=1e-12)
        if train:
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


def train_dagger(agent, env, out: str | Path, steps: int, batch: int = 8, lr: float = 1e-4, seed: int = 0,
                 ckpt_every: int = 50, config: dict | None = None, log=print) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    opt = torch.optim.AdamW(agent.parameters(), lr=lr)
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    ck_path = out / "checkpoint.pt"
    step = 0
    if ck_path.exists():
        ck = checkpoint.load(ck_path, "navigation")
        agent.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        step = ck["step"]
        log(f"[train_nav] resumed from {ck_path} at step {step}")
    log_f = open(out / "log.jsonl", "a")
    n = len(env.episodes)
    bar = tqdm(total=steps, initial=step, desc="dagger", unit="step")
    t0 = time.time()
    agent.train()
    last = {}
    while step < steps:
        idx = rng.integers(n, size=batch)
        l_tf = torch.stack([rollout(agent, env, int(i), "teacher", rng)[0] for i in idx]).mean()
        l_sf = torch.stack([rollout(agent, env, int(i), "sample", rng)[0] for i in idx]).mean()
        loss = 0.25 * l_tf + l_sf                                    # equ:finetune1
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(agent.parameters(), 10.0)
        opt.step()
        step += 1
        last = {"step": step, "total": float(loss.detach()), "tf": float(l_tf.detach()), "sf": float(l_sf.detach()),
                "time_s": time.time() - t0}
        log_f.write(json.dumps(last) + "\n")
        log_f.flush()
        bar.update(1)
        bar.set_postfix(loss=f"{last['total']:.3f}")
        if step % ckpt_every == 0 or step == steps:
            checkpoint.save(ck_path, kind="navigation", config=config or {}, model=agent.state_dict(),
                            optimizer=opt.state_dict(), step=step)
    bar.close()
    log_f.close()
    checkpoint.save(ck_path, kind="navigation", config=config or {}, model=agent.state_dict(), optimizer=opt.state_dict(), step=step)
    loss_curve_png(out / "log.jsonl", out / "loss_curve.png")
    return last


class ClosedLoopVER:
    """The trained agent behind the evaluation interface (reset/act) of ver_sim.evaluation.

    As DUET, when the step limit comes before a STOP, the last action goes to the visited node with
    the highest stop probability seen there (the episode then ends at that node)."""

    def __init__(self, agent, env):
        self.agent, self.env = agent.eval(), env

    def reset(self, obs, info):
        with torch.no_grad():
            self.ep = self.agent.start(obs)
        self.stop_scores: dict[str, float] = {}

    @torch.no_grad()
    def act(self, obs, info) -> int:
        d = self.agent.step(self.ep, obs, info)
        p = d["p_hat"] / d["p_hat"].sum().clamp(min=1e-12)
        self.stop_scores[d["current"]] = max(self.stop_scores.get(d["current"], 0.0), float(p[0]))
        choice = d["nodes"][int(torch.argmax(p))]
        if choice != d["current"] and self.env.steps >= self.env.max_steps - 1:
            best = max(self.stop_scores, key=self.stop_scores.get)
            choice = best
        return self.agent.to_env_action(d, choice, self.env.node_index)
