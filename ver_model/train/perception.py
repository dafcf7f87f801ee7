"""The perception training loop (nanoGPT-style: one readable function) and the evaluation pass.

AdamW at the paper's lr 1e-4 (§3.5) by default; progress bar with loss and samples/s; JSON-lines
log and a loss-curve PNG; atomic checkpoints, resumed after a kill; DistributedDataParallel when
torchrun sets WORLD_SIZE (gloo on CPU, nccl on GPU).
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, DistributedSampler
from tqdm import tqdm

from ..data import PerceptionDataset, collate
from ..perception import VERPerception
from ..perception_metrics import DetectionMetric, LayoutMetric, OccupancyMetric
from . import checkpoint
from .curves import loss_curve_png


def init_distributed(backend: str | None = None) -> tuple[int, int]:
    """(rank, world size) under torchrun, initialising the process group once (default backend: nccl
    with CUDA, else gloo); (0, 1) without it."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend or ("nccl" if torch.cuda.is_available() else "gloo"))
    rank = torch.distributed.get_rank() if world > 1 else 0
    return rank, world


def train(cfg, data: str | Path, out: str | Path, resume: bool = True, log=print) -> dict:
    rank, world = init_distributed()
    out = Path(out)
    tc = cfg.train
    torch.manual_seed(tc.seed)
    np.random.seed(tc.seed)
    dataset = PerceptionDataset(data, cfg.model)
    model = VERPerception(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    step = 0
    ck_path = out / "checkpoint.pt"
    if resume and ck_path.exists():
        ck = checkpoint.load(ck_path, "perception", cfg.to_dict()["model"])
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        step = ck["step"]
        if rank == 0:
            log(f"[train] resumed from {ck_path} at step {step}")
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model, find_unused_parameters=True)
    sampler = DistributedSampler(dataset, world, rank, shuffle=True, seed=tc.seed) if world > 1 else None
    g = torch.Generator().manual_seed(tc.seed + step)
    loader = DataLoader(dataset, batch_size=tc.batch_size, shuffle=sampler is None, sampler=sampler, collate_fn=collate,
                        num_workers=tc.workers, generator=g, drop_last=len(dataset) >= tc.batch_size)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        log(f"[train] config {cfg.name}:\n{cfg.dumps()}")
        log(f"[train] {len(dataset)} samples, {sum(p.numel() for p in model.parameters()):,} parameters, world size {world}")
    log_f = open(out / "log.jsonl", "a") if rank == 0 else None
    t_start = time.time()
    bar = tqdm(total=tc.steps, initial=step, desc="train", unit="step", disable=rank != 0)
    epoch = step * tc.batch_size * world // max(len(dataset), 1)
    model.train()
    last = {}
    while step < tc.steps:
        if sampler is not None:
            sampler.set_epoch(epoch)
        for batch in loader:
            t0 = time.time()
            outp = net(batch)
            loss, parts = model.loss(outp, batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if tc.grad_clip:
                torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
            opt.step()
            step += 1
            rate = len(batch["ids"]) * world / max(time.time() - t0, 1e-6)
            last = {"step": step, **parts, "samples_per_s": rate, "time_s": time.time() - t_start}
            if world > 1 and tc.check_sync:
                last["ranks_in_sync"] = ranks_in_sync(model)
            if rank == 0:
                bar.update(1)
                bar.set_postfix(loss=f"{parts['total']:.3f}", sps=f"{rate:.2f}")
                if step % tc.log_every == 0 or step == tc.steps:
                    log_f.write(json.dumps(last) + "\n")
                    log_f.flush()
                if step % tc.ckpt_every == 0 or step == tc.steps:
                    checkpoint.save(ck_path, kind="perception", config=cfg.to_dict(), model=model.state_dict(),
                                    optimizer=opt.state_dict(), step=step)
            over = tc.time_limit_min and (time.time() - t_start) > 60 * tc.time_limit_min
            if step >= tc.steps or over:
                break
        epoch += 1
        if tc.time_limit_min and (time.time() - t_start) > 60 * tc.time_limit_min:
            if rank == 0:
                log(f"[train] time limit of {tc.time_limit_min} min reached at step {step}")
            break
    bar.close()
    if rank == 0:
        checkpoint.save(ck_path, kind="perception", config=cfg.to_dict(), model=model.state_dict(),
                        optimizer=opt.state_dict(), step=step)
        log_f.close()
        loss_curve_png(out / "log.jsonl", out / "loss_curve.png")
        log(f"[train] step {step}: checkpoint {ck_path}, log {out / 'log.jsonl'}, curve {out / 'loss_curve.png'}")
    return {"step": step, **last}


def ranks_in_sync(model) -> bool:
    """True when every rank holds the same weights (exactly): all-gathers one flat copy per rank."""
    flat = torch.cat([p.detach().reshape(-1) for p in model.parameters()])
    gathered = [torch.empty_like(flat) for _ in range(torch.distributed.get_world_size())]
    torch.distributed.all_gather(gathered, flat)
    return all(torch.equal(gathered[0], g) for g in gathered[1:])


def decode_detections(logits: torch.Tensor, boxes: torch.Tensor, score_threshold: float = 0.05):
    """(Q, K) logits, (Q, 7) boxes -> boxes, classes (0..K-1), scores above the threshold."""
    p = logits.sigmoid()
    s, c = p.max(-1)
    keep = s >= score_threshold
    return boxes[keep].numpy(), c[keep].numpy(), s[keep].numpy()


@torch.no_grad()
def evaluate(model: VERPerception, dataset: PerceptionDataset, limit: int | None = None) -> dict:
    model.eval()
    n_levels = len(model.shapes)
    occ = [OccupancyMetric() for _ in range(n_levels)]
    det, lay = DetectionMetric(0.5), LayoutMetric()
    n = len(dataset) if limit is None else min(limit, len(dataset))
    for i in tqdm(range(n), desc="evaluate", unit="vp"):
        b = collate([dataset[i]])
        out = model(b)
        for lvl in range(n_levels):
            occ[lvl].add(out["occupancy"][lvl][0].argmax(0).numpy(), b["occupancy"][lvl][0].numpy())
        pb, pc, ps = decode_detections(out["det_logits"][0], out["det_boxes"][0])
        tcls, tbox = b["targets"][0]
        det.add(b["ids"][0], pb, pc, ps, tbox.numpy(), tcls.numpy())
        if bool(b["layout_valid"][0]):
            lay.add(out["layout"][0].numpy(), b["layout"][0].numpy())
    res = {"levels": {}}
    for lvl, m in enumerate(occ):
        z, y, x = model.shapes[lvl]
        res["levels"][f"{z}x{y}x{x}"] = m.compute()
    res.update(det.compute())
    res.update(lay.compute())
    res["samples"] = n
    return res
