"""Navigation training on batches of episodes: offline pretraining (§3.5: MLM, SAP and, for REVERIE,
OG, one task per mini-batch at equal ratios) and finetuning in closed loop with DAgger over the env's
`features` mode (supplementary `equ:finetune1`: 0.25 L_tf + L_sf + L_OG). A mini-batch is B episodes
rolled out together (ver_sim.vector_env); B = 1 is the same code.

Pretraining samples instruction-path pairs offline (the benchmark's ground-truth paths) and runs the
agent along the path: SAP is the action loss at every step of that path (the ground-truth history is
the memory), MLM masks 15% of the words and predicts them from the text outputs of the global MLT
over [E; G] at the end of the path, OG is the object-grounding cross-entropy wherever the target object
is visible (REVERIE's goal viewpoints, as DUET supervises it).

The teacher (ver_sim.vector_env.teacher_node; train_nav.py --teacher) follows the reference path while the walk
does (read as the order of its first visits by default, so no visited node is named where an R4R reference goes
back), else it is DUET's goal-directed expert: STOP at the goal, else the observed, unvisited node with the least
d(cur, j) + d(j, goal) (visited ones too under the "revisit" fusion, where they are legal). Per decision the action loss is the NLL of the fused
p_hat (Eq. 9) at the teacher's node, plus the cross-entropy of the global p_g (§3.5), plus
`focal_weight` x CenterNet's focal loss of the volume state against a Gaussian heatmap (`sigma` cells)
around the teacher's cell when the teacher is local (STOP or a candidate) (§3.5); the mean over the
batch's decisions. OG is its own term. Sampled rollouts end at the goal, as DUET ends them.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from ver_sim.progress import progress

from ..state import centernet_focal, gaussian_heatmap
from . import checkpoint
from .curves import loss_curve_png, open_log
from .device import autocast, init_distributed, resolve_device  # noqa: F401 (re-exported for the scripts)
from .perception import ranks_in_sync


@dataclass
class LossConfig:
    focal_weight: float = 1.0          # the volume-state heatmap term (paper: 1, unweighted)
    sigma: float = 3.0                 # Gaussian heatmap sigma in cells (paper: 3.0)
    global_weight: float = 1.0         # the CE of p_g (paper: §3.5)
    stop_at_goal: bool = True          # sampled rollouts end at the goal (DUET)
    tf_weight: float = 0.25            # DAgger: the teacher-forced term's weight (equ:finetune1: 0.25)
    student: str = "sample"            # DAgger's student rollout: sample (the paper, DUET) or argmax
    mlm_ratio: float = 0.15

    def __post_init__(self):
        if self.student not in ("sample", "argmax"):   # "teacher" would make DAgger two teacher-forced rollouts
            raise ValueError(f"LossConfig.student must be 'sample' or 'argmax', got {self.student!r}")


class Stats:
    """Running sums of a rollout's decisions: loss terms and teacher agreement."""

    def __init__(self, device):
        self.terms: dict[str, list[torch.Tensor]] = {}
        self.hits = 0
        self.decisions = 0
        self.stop_at_goal: list[float] = []
        self.stop_elsewhere: list[float] = []

    def add(self, name: str, values: torch.Tensor) -> None:
        if values.numel():
            self.terms.setdefault(name, []).append(values.float())

    def mean(self, name: str) -> torch.Tensor | None:
        v = self.terms.get(name)
        return torch.cat(v).mean() if v else None


def _step_losses(d: dict, obs: dict, stats: Stats, loss_cfg: LossConfig, action_loss: bool, og: bool) -> None:
    active, teacher, current = obs["active"], obs["teacher"], obs["current"]
    rows = torch.nonzero(active & (teacher >= 0)).flatten()
    if not len(rows):
        return
    t = teacher[rows]
    p_hat = d["p_hat"][rows]
    pick = p_hat.gather(1, t[:, None])[:, 0]
    with torch.no_grad():
        stats.hits += int((p_hat.argmax(1) == t).sum())
        stats.decisions += len(rows)
        stop = p_hat.gather(1, current[rows][:, None])[:, 0]
        at_goal = t == current[rows]
        stats.stop_at_goal += stop[at_goal].tolist()
        stats.stop_elsewhere += stop[~at_goal].tolist()
    if action_loss:
        legal = d["legal"][rows].gather(1, t[:, None])[:, 0]            # a teacher outside the legal set: no term
        stats.add("nav", -torch.log(pick[legal].clamp(min=1e-8)))
        if d["p_g"] is not None and loss_cfg.global_weight:
            pg = d["p_g"][rows].gather(1, t[:, None])[:, 0]
            stats.add("global", -torch.log(pg[legal].clamp(min=1e-8)) * loss_cfg.global_weight)
        if d["state_logits"] is not None and loss_cfg.focal_weight:
            hit = (d["slots"][rows] == t[:, None]) & d["valid"][rows]        # the teacher among [STOP] + candidates
            local = hit.any(1)
            if local.any():
                j = hit.float().argmax(1)
                cell = d["cells"][rows].gather(1, j[:, None, None].expand(-1, 1, 2))[:, 0]
                logits = d["state_logits"][rows][local]
                heat = gaussian_heatmap(cell[local], tuple(logits.shape[1:]), sigma=loss_cfg.sigma)
                stats.add("focal", centernet_focal(torch.sigmoid(logits.float()), heat, per_sample=True)
                          * loss_cfg.focal_weight)
    if og and d["obj_logits"] is not None and "obj_target" in obs:
        tgt = obs["obj_target"]
        orows = torch.nonzero(active & (tgt >= 0)).flatten()
        if len(orows):
            stats.add("og", torch.nn.functional.cross_entropy(d["obj_logits"][orows], tgt[orows], reduction="none"))


def next_choice(agent, d: dict, obs: dict, feedback: str, generator: torch.Generator | None = None,
                end_at_goal: bool = False) -> torch.Tensor:
    """The node slot (B,) each episode moves to after decision d. feedback: teacher (the teacher's node), sample or
    argmax (the student's); end_at_goal: a student at the goal stops there (DUET ends sampled rollouts at the goal)."""
    if feedback == "teacher":
        return obs["teacher"].clamp(min=0)
    if feedback not in ("sample", "argmax"):
        raise ValueError(f"feedback must be teacher, sample or argmax, got {feedback!r}")
    with torch.no_grad():
        choice = agent.choose(d, feedback, generator)
    if end_at_goal:
        choice = torch.where(obs["teacher"] == obs["current"], obs["current"], choice)
    return choice


def rollout(agent, venv, episodes, feedback: str, loss_cfg: LossConfig | None = None, train: bool = True,
            action_loss: bool = True, og: bool = True, generator: torch.Generator | None = None,
            ids: torch.Tensor | None = None, amp: bool = False):
    """Roll out len(episodes) episodes together. feedback: teacher (follow the teacher), sample (student,
    sampled), argmax (student, greedy); a student's training rollout ends at the goal (`stop_at_goal`).
    -> (Stats, the final batch tensors, state)."""
    loss_cfg = loss_cfg or LossConfig()
    batch = venv.reset(episodes)
    obs = agent.inputs(batch)
    stats = Stats(agent.device)
    with autocast(agent.device, amp):
        state = agent.start(obs, ids)
    for _ in range(venv.max_steps):
        if not obs["active"].any():
            break
        with autocast(agent.device, amp):
            d = agent.step(state, obs)
        if train:
            _step_losses(d, obs, stats, loss_cfg, action_loss, og)
        choice = next_choice(agent, d, obs, feedback, generator, end_at_goal=train and loss_cfg.stop_at_goal)
        batch = venv.step(agent.to_env_actions(choice, obs["current"]))
        obs = agent.inputs(batch)
    return stats, obs, state


def mlm_loss(agent, venv, episodes, generator: torch.Generator, loss_cfg: LossConfig | None = None,
             amp: bool = False) -> tuple[torch.Tensor, Stats]:
    """MLM (§3.5): mask `mlm_ratio` of each instruction's words (at least one), walk the ground-truth
    paths with the masked instructions, predict the masked words from the text outputs of the global
    MLT over [E; G] at each path's end."""
    loss_cfg = loss_cfg or LossConfig()
    obs = agent.inputs(venv.reset(episodes))
    ids, _, words = agent.tokens(obs)
    words = words & obs["active"][:, None]
    r = torch.rand(ids.shape, generator=generator, device="cpu").to(ids.device)
    pick = words & (r < loss_cfg.mlm_ratio)
    none = words.any(1) & ~pick.any(1)                         # at least one masked word per instruction
    first = (r + (~words) * 2).argmin(1)
    pick[none, first[none]] = True
    labels = torch.where(pick, ids, torch.full_like(ids, -100))
    masked = torch.where(pick, torch.full_like(ids, agent.mask_id), ids)
    stats, obs, state = rollout(agent, venv, episodes, "teacher", loss_cfg, train=False, ids=masked, amp=amp)
    with autocast(agent.device, amp):
        logits = agent.mlm_logits(state, obs)
    return torch.nn.functional.cross_entropy(logits.float().flatten(0, 1), labels.flatten(), ignore_index=-100), stats


def pretrain_loss(agent, task: str, venv, episodes, generator, loss_cfg: LossConfig, amp: bool = False):
    """One mini-batch of a pretraining task: mlm, sap (the action loss along the ground-truth path) or og.
    -> (loss or None, Stats)."""
    if task == "mlm":
        return mlm_loss(agent, venv, episodes, generator, loss_cfg, amp)
    if task == "sap":
        st = rollout(agent, venv, episodes, "teacher", loss_cfg, og=False, amp=amp)[0]
        return action_total(st), st
    if task == "og":
        st = rollout(agent, venv, episodes, "teacher", loss_cfg, action_loss=False, amp=amp)[0]
        return st.mean("og"), st
    raise ValueError(f"unknown pretraining task {task!r} (mlm, sap, og)")


def action_total(st: Stats) -> torch.Tensor | None:
    """The action loss of a rollout: the mean over its decisions of NLL(p_hat) + CE(p_g) + focal."""
    parts = [st.mean(k) for k in ("nav", "global", "focal")]
    parts = [p for p in parts if p is not None]
    return sum(parts) if parts else None


def _average_gradients(model, world: int) -> None:
    """DistributedDataParallel's reduction (the mean of the ranks' gradients), done by hand because the
    agent steps through `step`, not `forward`; every parameter takes part, unused ones with zeros."""
    for p in model.parameters():
        if not p.requires_grad:
            continue
        if p.grad is None:
            p.grad = torch.zeros_like(p)
        torch.distributed.all_reduce(p.grad)
        p.grad /= world


@dataclass
class OptimConfig:
    lr: float = 1e-4
    warmup: int = 0                    # linear warm-up steps
    schedule: str = "constant"         # constant | cosine (to `min_lr_ratio` x lr at the last step)
    min_lr_ratio: float = 0.1
    weight_decay: float = 0.01
    clip: float = 10.0
    ema: float = 0.0                   # decay of WeightEMA (0: off; not in the paper)


class WeightEMA:
    """An exponential moving average of the weights (Polyak averaging; not in the paper), kept beside the
    trained ones: after update t, shadow <- d shadow + (1 - d) weights with d = min(decay, (1 + t) / (10 + t)),
    the warm-up of TensorFlow's ExponentialMovingAverage(num_updates), so the first updates are not frozen at
    the initial weights. Buffers that are not floating point (counts, masks) are copied."""

    def __init__(self, model: torch.nn.Module, decay: float, state: dict | None = None):
        if not 0.0 < decay < 1.0:
            raise ValueError(f"the weight EMA's decay must lie in (0, 1), got {decay}")
        self.decay = decay
        now = model.state_dict()
        if state is not None and set(state) != set(now):
            raise ValueError("the checkpoint's model_ema does not have the model's entries")
        self.state = {k: (state[k] if state is not None else v).detach().clone().to(v.device) for k, v in now.items()}

    @torch.no_grad()
    def update(self, model: torch.nn.Module, step: int) -> None:
        d = min(self.decay, (1 + step) / (10 + step))
        for k, v in model.state_dict().items():
            s = self.state[k]
            if s.is_floating_point():
                s.lerp_(v.detach().to(s.dtype), 1.0 - d)
            else:
                s.copy_(v)


def lr_at(step: int, steps: int, oc: OptimConfig, time_frac: float = 0.0) -> float:
    """Linear warm-up, then constant or cosine. Under a time limit the cosine follows whichever of the
    step budget and the time budget (time_frac, elapsed / limit) is further along, so a run ended by its
    time limit still ends at the low learning rate."""
    if oc.warmup and step < oc.warmup:
        return oc.lr * (step + 1) / oc.warmup
    if oc.schedule == "cosine":
        f = max((step - oc.warmup) / max(1, steps - oc.warmup), time_frac)
        return oc.lr * (oc.min_lr_ratio + (1 - oc.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * min(f, 1.0))))
    if oc.schedule != "constant":
        raise ValueError(f"schedule must be constant or cosine, got {oc.schedule!r}")
    return oc.lr


def train_nav(agent, venvs: dict, out: str | Path, steps: int, stage: str = "dagger", lr: float | OptimConfig = 1e-4,
              seed: int = 0, ckpt_every: int = 50, config: dict | None = None,
              tasks: tuple[str, ...] = ("mlm", "sap", "og"), loss_cfg: LossConfig | None = None, amp: bool = False,
              check_sync: bool = False, time_limit_min: float | None = None, log=print, resume: bool = True) -> dict:
    """stage 'pretrain': one task per mini-batch, cycling through `tasks` (equal ratios; og only on
    REVERIE); stage 'dagger': 0.25 L_tf + L_sf + L_OG per mini-batch (equ:finetune1; `loss_cfg.tf_weight`
    and `loss_cfg.student` depart from it). venvs:
    {dataset: VectorVLNEnv}; a mini-batch is num_envs episodes of one dataset, cycling through them.
    Resumes from OUT/checkpoint.pt (unless `resume` is false), where its config (agent, vocab, features,
    feature_source) is `config`'s (ver_model.provenance.check_resume). Under torchrun every rank draws its own
    episodes and the gradients are averaged (gloo on CPU, nccl on CUDA)."""
    device = agent.device
    rank, world = init_distributed("nccl" if device.type == "cuda" else "gloo")
    oc = lr if isinstance(lr, OptimConfig) else OptimConfig(lr=lr)
    loss_cfg = loss_cfg or LossConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    opt = torch.optim.AdamW([p for p in agent.parameters() if p.requires_grad], lr=oc.lr, weight_decay=oc.weight_decay)
    rng = np.random.default_rng([seed, rank])
    gen = torch.Generator().manual_seed(seed * 1000 + rank)
    torch.manual_seed(seed)
    ck_path = out / "checkpoint.pt"
    step = 0
    ema_state = None
    if resume and ck_path.exists():
        ck = checkpoint.load(ck_path, "navigation")
        if config is not None:              # the same agent, vocabulary and VER source, or a clear error
            from ..provenance import check_resume

            check_resume(ck_path, ck["config"], config)
        agent.load_state_dict(ck["model"])
        if "optimizer" in ck:
            opt.load_state_dict(ck["optimizer"])
            step = ck["step"]
            ema_state = ck.get("model_ema")
            log(f"[train_nav] resumed {stage} from {ck_path} at step {step}")
        else:     # a pretraining-only run's result (its weights at step 0): this stage starts from them, with a fresh
            # optimiser and weight EMA, as it does straight after pretraining in one run
            log(f"[train_nav] {stage} starts from the weights of {ck_path} (a pretraining-only run's)")
    ema = WeightEMA(agent, oc.ema, ema_state) if oc.ema else None

    def save() -> None:
        extra = {"model_ema": ema.state} if ema else {}
        checkpoint.save(ck_path, kind="navigation", config=meta, model=agent.state_dict(),
                        optimizer=opt.state_dict(), step=step, **extra)
    names = sorted(venvs)
    if stage == "pretrain":
        plan = [(t, d) for t in tasks for d in names if t != "og" or d == "reverie"]
    elif stage == "dagger":
        plan = [("dagger", d) for d in names]
    else:
        raise ValueError(f"stage must be 'pretrain' or 'dagger', got {stage!r}")
    if not plan:
        raise ValueError(f"no pretraining task applies to datasets {names} (tasks {tasks})")
    meta = {**(config or {}), "loss": asdict(loss_cfg), "optim": asdict(oc)}
    log_f = open_log(out / "log.jsonl", step) if rank == 0 else None
    bar = progress(total=steps, initial=step, desc=stage, unit="step", disable=rank != 0)
    t0 = time.time()
    agent.train()
    last = {}
    while step < steps:
        if time_limit_min and time.time() - t0 > time_limit_min * 60:
            log(f"[train_nav] {stage}: time limit {time_limit_min} min reached at step {step}")
            break
        task, dname = plan[step % len(plan)]
        venv = venvs[dname]
        idx = rng.integers(len(venv.episodes), size=venv.num_envs).tolist()
        for g in opt.param_groups:
            g["lr"] = lr_at(step, steps, oc, (time.time() - t0) / (60 * time_limit_min) if time_limit_min else 0.0)
        decisions = 0
        if task == "dagger":
            tf = rollout(agent, venv, idx, "teacher", loss_cfg, generator=gen, amp=amp)[0]
            sf = rollout(agent, venv, idx, loss_cfg.student, loss_cfg, generator=gen, amp=amp)[0]
            tf_a, sf_a = action_total(tf), action_total(sf)
            ogs = [x for x in (tf.mean("og"), sf.mean("og")) if x is not None]
            og_l = sum(ogs) / len(ogs) if ogs else None
            terms = [x for x in (None if tf_a is None else loss_cfg.tf_weight * tf_a, sf_a, og_l) if x is not None]
            loss = sum(terms) if terms else None                                 # equ:finetune1
            parts = {"tf": _f(tf_a), "sf": _f(sf_a), "og": _f(og_l), "acc_tf": tf.hits / max(tf.decisions, 1)}
            decisions = tf.decisions + sf.decisions
        else:
            loss, st = pretrain_loss(agent, task, venv, idx, gen, loss_cfg, amp)
            parts = {task: _f(loss)}
            if task == "sap":
                parts["acc"] = st.hits / max(st.decisions, 1)
                parts.update({k: _f(st.mean(k)) for k in ("nav", "global", "focal")})
            decisions = st.decisions
        if loss is None:                                  # nothing to learn from (og with no visible target)
            loss = sum(p.sum() * 0 for p in agent.parameters() if p.requires_grad)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if world > 1:
            _average_gradients(agent, world)
        gnorm = torch.nn.utils.clip_grad_norm_(agent.parameters(), oc.clip)
        opt.step()
        step += 1
        if ema:
            ema.update(agent, step)
        last = {"step": step, "stage": stage, "task": task, "dataset": dname, "total": float(loss.detach()), **parts,
                "grad_norm": float(gnorm), "lr": opt.param_groups[0]["lr"], "decisions": decisions,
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
            save()
    bar.close()
    if rank == 0:
        log_f.close()
        save()
        loss_curve_png(out / "log.jsonl", out / "loss_curve.png")
    return last


def _f(x) -> float | None:
    return None if x is None else float(x.detach() if torch.is_tensor(x) else x)


@torch.no_grad()
def teacher_replay(agent, venv, episodes: list[int], amp: bool = False) -> dict:
    """Teacher-forced replays: how often p_hat's argmax is the teacher's action, and the mean STOP
    probability at the goal and elsewhere (the diagnosis of a model that does not fit)."""
    agent.eval()
    hits = decisions = 0
    at_goal, elsewhere = [], []
    for i in range(0, len(episodes), venv.num_envs):
        st = rollout(agent, venv, episodes[i:i + venv.num_envs], "teacher", train=True, action_loss=False, og=False, amp=amp)[0]
        hits, decisions = hits + st.hits, decisions + st.decisions
        at_goal += st.stop_at_goal
        elsewhere += st.stop_elsewhere
    return {"teacher_accuracy": hits / max(decisions, 1), "decisions": decisions,
            "p_stop_at_goal": float(np.mean(at_goal)) if at_goal else float("nan"),
            "p_stop_elsewhere": float(np.mean(elsewhere)) if elsewhere else float("nan"),
            "w_g": float(torch.sigmoid(agent.global_head.w_g))}


def feature_stats(cache, scans_viewpoints: dict[str, list[str]], scale: str = "channel",
                  channel_axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation (C, Z, Y, X) of a feature cache over the given viewpoints. The mean is
    per (channel, cell); the scale is per channel (`scale="channel"`: the root of the mean over cells of
    each cell's variance, the same at every cell) or per (channel, cell) (`"cell"`, the form of before:
    a class of the oracle VER that training never saw at a cell has a std of 0 there, clamped to 1e-3,
    so one such cell in an unseen house enters the agent as 1000). `channel_axis`: where the channels are (0 for the
    VER's (C, Z, Y, X); -1 for a views cache's (V, C), whose views take the place of the cells)."""
    if scale not in ("channel", "cell"):
        raise ValueError(f"feature_stats: scale must be 'channel' or 'cell', got {scale!r}")
    s = s2 = None
    n = 0
    for scan, vids in scans_viewpoints.items():
        for v in vids:
            f = cache.get(scan, v).astype(np.float64)
            s = f if s is None else s + f
            s2 = f * f if s2 is None else s2 + f * f
            n += 1
    if not n:
        raise ValueError("feature_stats: no viewpoints")
    mean = s / n
    var = np.maximum(s2 / n - mean * mean, 0.0)
    if scale == "channel":
        v = np.moveaxis(var, channel_axis, 0)
        v = np.broadcast_to(v.reshape(len(v), -1).mean(1).reshape(-1, *([1] * (v.ndim - 1))), v.shape)
        var = np.moveaxis(v, 0, channel_axis)
    return mean.astype(np.float32), np.sqrt(var).astype(np.float32)
