"""The perception training loop (nanoGPT-style: one readable function) and the evaluation pass.

AdamW at the paper's lr 1e-4 (§3.5) by default; progress bar with loss and samples/s; JSON-lines
log and a loss-curve PNG; atomic checkpoints, resumed after a kill; DistributedDataParallel when
torchrun sets WORLD_SIZE (gloo on CPU, nccl on GPU).
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, DistributedSampler

from ver_sim.categories import CLASS_NAMES, EMPTY, IGNORE
from ver_sim.fusion import OBSERVED
from ver_sim.dataset import DatasetError
from ver_sim.geometry import GridSpec
from ver_sim.progress import progress

from ..data import PerceptionDataset, collate, label_counts, to_device
from ..heads.image_semantic import lift_image_classes, pixel_confusion
from ..losses import class_enet_weights, class_frequency_weights
from ..perception import VERPerception
from ..perception_metrics import DetectionMetric, LayoutMetric, OccupancyMetric, boxes_localised, boxes_seeded
from . import checkpoint
from .curves import loss_curve_png, open_log
from .device import autocast, init_distributed, resolve_device  # noqa: F401 (init_distributed: re-exported)


def train(cfg, data: str | Path, out: str | Path, resume: bool = True, device: str = "auto", log=print) -> dict:
    """Train on the rendered dataset `data`; `device` auto|cpu|cuda[:i] (under torchrun each rank takes
    the GPU of its LOCAL_RANK and nccl; gloo on the CPU)."""
    dev = resolve_device(device)
    rank, world = init_distributed("nccl" if dev.type == "cuda" else "gloo")
    out = Path(out)
    tc = cfg.train
    torch.manual_seed(tc.seed)
    np.random.seed(tc.seed)
    dataset = PerceptionDataset(data, cfg.model, visibility=cfg.loss.unobserved_weight != 1)
    if cfg.loss.unobserved_weight != 1:                         # the loss reads every supervised level's mask
        first = {}
        for i, (f, _) in enumerate(dataset.items):
            first.setdefault(f, i)
        for f, i in first.items():
            missing = [k for k in dataset.keys if dataset.visibility(i, k) is None]
            if missing:
                raise DatasetError(f"{f}: no visibility masks for the grids {missing}: loss.unobserved_weight needs "
                                   "them (render the data again with scripts/render_dataset.py, which writes them for "
                                   "grids of up to 16x60x60 cells, or leave loss.unobserved_weight at 1)")
    # what the checkpoint records of its data: the folder, its files and viewpoints, and the rig its views were
    # rendered with (None where the files do not agree on one); the viewer and live mode compare their views with it
    inputs = {"path": str(data), "files": len({f for f, _ in dataset.items}), "viewpoints": len(dataset),
              "rig": dataset.rig}
    model = VERPerception(cfg)
    if cfg.loss.class_weights in ("frequency", "enet"):
        counts = label_counts(dataset)
        if cfg.model.occupancy_split:                           # the class term weighs occupied cells alone
            counts[0] = 0
        model.class_weights.copy_(class_frequency_weights(counts) if cfg.loss.class_weights == "frequency"
                                  else class_enet_weights(counts, cfg.loss.enet_c))
        if rank == 0:
            log(f"[train] class weights ({cfg.loss.class_weights}): " + ", ".join(
                f"{CLASS_NAMES[k]} {float(w):.2f}" for k, w in enumerate(model.class_weights)))
    elif cfg.loss.class_weights != "none":
        raise ValueError(f"loss.class_weights must be none, frequency or enet, got {cfg.loss.class_weights!r}")
    model.to(dev)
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
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[dev.index] if dev.type == "cuda" else None,
                                                        find_unused_parameters=True)
    sampler = DistributedSampler(dataset, world, rank, shuffle=True, seed=tc.seed) if world > 1 else None
    g = torch.Generator().manual_seed(tc.seed + step)
    loader = DataLoader(dataset, batch_size=tc.batch_size, shuffle=sampler is None, sampler=sampler, collate_fn=collate,
                        num_workers=tc.workers, generator=g, drop_last=len(dataset) >= tc.batch_size,
                        pin_memory=dev.type == "cuda", persistent_workers=tc.workers > 0)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        log(f"[train] config {cfg.name}:\n{cfg.dumps()}")
        log(f"[train] {len(dataset)} samples, {sum(p.numel() for p in model.parameters()):,} parameters, "
            f"world size {world}, device {dev}")
    log_f = open_log(out / "log.jsonl", step) if rank == 0 else None
    t_start = time.time()
    bar = progress(total=tc.steps, initial=step, desc="train", unit="step", disable=rank != 0)
    epoch = step * tc.batch_size * world // max(len(dataset), 1)
    model.train()
    last = {}
    while step < tc.steps:
        if sampler is not None:
            sampler.set_epoch(epoch)
        for batch in loader:
            t0 = time.time()
            for grp in opt.param_groups:
                grp["lr"] = lr_at(step, tc, (time.time() - t_start) / (60 * tc.time_limit_min) if tc.time_limit_min else 0.0)
            batch = to_device(batch, dev)
            with autocast(dev, tc.amp):
                outp = net(batch)
                loss, parts = model.loss(outp, batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if tc.grad_clip:
                torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
            opt.step()
            step += 1
            rate = len(batch["ids"]) * world / max(time.time() - t0, 1e-6)
            last = {"step": step, **parts, "lr": opt.param_groups[0]["lr"], "samples_per_s": rate,
                    "time_s": time.time() - t_start}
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
                                    optimizer=opt.state_dict(), step=step, data=inputs)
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
                        optimizer=opt.state_dict(), step=step, data=inputs)
        log_f.close()
        loss_curve_png(out / "log.jsonl", out / "loss_curve.png")
        log(f"[train] step {step}: checkpoint {ck_path}, log {out / 'log.jsonl'}, curve {out / 'loss_curve.png'}")
    return {"step": step, **last}


def lr_at(step: int, tc, time_frac: float = 0.0) -> float:
    """Linear warm-up over `warmup` steps, then constant or cosine down to min_lr_ratio x lr at `steps`,
    or at the time limit where that comes first (time_frac = elapsed / limit)."""
    if tc.warmup and step < tc.warmup:
        return tc.lr * (step + 1) / tc.warmup
    if tc.schedule == "cosine":
        f = min(1.0, max((step - tc.warmup) / max(1, tc.steps - tc.warmup), time_frac))
        return tc.lr * (tc.min_lr_ratio + (1 - tc.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * f)))
    if tc.schedule != "constant":
        raise ValueError(f"train.schedule must be constant or cosine, got {tc.schedule!r}")
    return tc.lr


def ranks_in_sync(model) -> bool:
    """True when every rank holds the same weights (exactly): all-gathers one flat copy per rank."""
    flat = torch.cat([p.detach().reshape(-1) for p in model.parameters()])
    gathered = [torch.empty_like(flat) for _ in range(torch.distributed.get_world_size())]
    torch.distributed.all_gather(gathered, flat)
    return all(torch.equal(gathered[0], g) for g in gathered[1:])


def decode_detections(logits: torch.Tensor, boxes: torch.Tensor, score_threshold: float = 0.05,
                      per_class: bool = False):
    """(Q, K) logits, (Q, 7) boxes -> boxes, classes (0..K-1), scores (numpy) of the queries whose top class
    probability is at least the threshold. per_class: each kept query's box once for every class, scored by that
    class's probability (VoteNet's and 3DETR's `per_class_proposal`); otherwise once, for its top class."""
    p = logits.float().sigmoid()
    s, c = p.max(-1)
    keep = s >= score_threshold
    if per_class:
        q, k = int(keep.sum()), p.shape[-1]
        cls = torch.arange(k, device=p.device).repeat(q)
        return (boxes[keep].float().repeat_interleave(k, 0).cpu().numpy(), cls.cpu().numpy(),
                p[keep].reshape(-1).cpu().numpy())
    return boxes[keep].float().cpu().numpy(), c[keep].cpu().numpy(), s[keep].cpu().numpy()


# How the query boxes become scored detections for mAP / mAR: the first is the headline protocol (the tables'
# main columns); the others are measured in the same pass. 0.05 is VoteNet's and 3DETR's `conf_thresh`; AP can
# only grow as lower-scored detections are added (the interpolated precision at the earlier recalls stays), so
# "every query" bounds what the threshold costs; per class is the peers' `per_class_proposal`.
DET_PROTOCOLS = {"top class, score >= 0.05": (0.05, False), "top class, every query": (0.0, False),
                 "every class, every query": (0.0, True)}
DET_THRESHOLDS = (0.25, 0.5)


def pixel_iou(confusion: np.ndarray) -> dict:
    """Per-pixel IoU of the 2D semantic head from its (17, 17) confusion: per class 1..16 (None where a class is
    neither labelled nor predicted), their mean over the classes labelled, and pixel accuracy."""
    tp = np.diag(confusion).astype(float)
    union = confusion.sum(0) + confusion.sum(1) - tp
    labelled = confusion.sum(1) > 0
    per = [float(100 * tp[k] / union[k]) if union[k] else None for k in range(1, len(tp))]
    miou = float(np.mean([100 * tp[k] / union[k] for k in range(1, len(tp)) if labelled[k]])) if labelled[1:].any() else 0.0
    return {"miou": miou, "per_class_iou": per, "pixel_acc": float(100 * tp.sum() / max(confusion.sum(), 1))}


@torch.no_grad()
def evaluate(model: VERPerception, dataset: PerceptionDataset, limit: int | None = None, device=None,
             zero_images: bool = False, amp: bool = False, occupied_above: float | None = None) -> dict:
    """IoU / mIoU (and per class) at every level, mAP and mAR at IoU 0.25 and 0.5, layout 3D IoU.
    zero_images: every view's RGB (and depth) set to zero (does the model read its images?); occupied_above: read
    the volume in two stages at that p_occ (losses.occupancy_classes; default the model's own decision,
    VERPerception.classes)."""
    model.eval()
    dev = next(model.parameters()).device if device is None else torch.device(device)
    n_levels = len(model.shapes)
    occ = [OccupancyMetric() for _ in range(n_levels)]
    occ_seen = [OccupancyMetric() for _ in range(n_levels)]     # observed cells only (the Occ3D convention)
    occ_unseen = [OccupancyMetric() for _ in range(n_levels)]   # the rest: cells no view reaches (completion)
    keys = ["x".join(str(v) for v in shape) for shape in model.shapes]
    seen_count = [0] * n_levels
    det = {(name, t): DetectionMetric(t) for name in DET_PROTOCOLS for t in DET_THRESHOLDS}
    kept = dict.fromkeys(DET_PROTOCOLS, 0)
    det_diag = {"gt": 0, "localised": 0, "seeded": 0}
    lo, hi = (torch.tensor(v, device=dev) for v in (model.cfg.model.lo, model.cfg.model.hi))
    lay = LayoutMetric()
    n = len(dataset) if limit is None else min(limit, len(dataset))
    confusion = None                                            # 2D (label, prediction) counts (model.image_semantic)
    lift_occ = [OccupancyMetric() for _ in range(n_levels)]     # the 2D head's classes voxelised by depth
    lift_fused = [OccupancyMetric() for _ in range(n_levels)]
    lifted_count = 0
    specs = [GridSpec(tuple(model.cfg.model.lo), tuple(model.cfg.model.hi), tuple(shape)) for shape in model.shapes]
    for i in progress(range(n), desc="evaluate (images zeroed)" if zero_images else "evaluate", unit="vp"):
        b = to_device(collate([dataset[i]]), dev, zero_images)
        with autocast(dev, amp):
            out = model(b)
        grids = []                                              # (prediction, label) of each level, numpy
        for lvl in range(n_levels):
            pred = model.classes(out["occupancy"][lvl], occupied_above)[0].cpu().numpy()
            gt = b["occupancy"][lvl][0].cpu().numpy()
            occ[lvl].add(pred, gt)
            grids.append((pred, gt))
            vis = dataset.visibility(i, keys[lvl])
            if vis is not None:
                occ_seen[lvl].add(pred, np.where(vis == OBSERVED, gt, IGNORE))
                occ_unseen[lvl].add(pred, np.where(vis == OBSERVED, IGNORE, gt))
                seen_count[lvl] += 1
        if "image_semantic" in out and "semantic" in b:
            c = pixel_confusion(out["image_semantic"], b["semantic"])
            confusion = c if confusion is None else confusion + c
        if "image_semantic" in out and "depth" in b and not zero_images:
            lifted = lift_image_classes(out["image_semantic"], b, specs)
            lifted_count += 1
            for lvl, (grid, (pred, gt)) in enumerate(zip(lifted, grids)):
                lift_occ[lvl].add(grid, gt)
                lift_fused[lvl].add(np.where((pred != EMPTY) & (grid != EMPTY), grid, pred), gt)
        tcls, tbox = (t.cpu().numpy() for t in b["targets"][0])
        for name, (thr, per_class) in DET_PROTOCOLS.items():
            pb, pc, ps = decode_detections(out["det_logits"][0], out["det_boxes"][0], thr, per_class)
            for t in DET_THRESHOLDS:
                det[name, t].add(b["ids"][0], pb, pc, ps, tbox, tcls)
            kept[name] += len(pb)
        det_diag["gt"] += len(tbox)
        det_diag["localised"] += boxes_localised(out["det_boxes"][0].float().cpu().numpy(), tbox)
        if "det_refs" in out:                                   # the deformable head's starting points, in metres
            det_diag["seeded"] += boxes_seeded((lo + out["det_refs"][0].float() * (hi - lo)).cpu().numpy(), tbox)
        if bool(b["layout_valid"][0]):
            lay.add(out["layout"][0].float().cpu().numpy(), b["layout"][0].cpu().numpy())
    res = {"levels": {}}
    for lvl, m in enumerate(occ):
        res["levels"][keys[lvl]] = {**m.compute(), "confusion": m.hist.tolist()}    # [label][prediction] cells
    if lifted_count:
        # the 2D head's classes voxelised by the views' depth (no 3D inference), and the volume's occupancy with
        # those classes where a lifted surface falls in an occupied cell: a diagnostic of what the 3D heads drop
        res["lifted_2d"] = {keys[lvl]: m.compute() for lvl, m in enumerate(lift_occ)}
        res["lifted_2d_fused"] = {keys[lvl]: m.compute() for lvl, m in enumerate(lift_fused)}
    res["levels_observed"] = {keys[lvl]: {**occ_seen[lvl].compute(), "confusion": occ_seen[lvl].hist.tolist()}
                              for lvl in range(n_levels) if seen_count[lvl] == n}
    # the amodal table splits into these two: its confusion is their sum (what the views reach and what they do not)
    res["levels_unobserved"] = {keys[lvl]: {**occ_unseen[lvl].compute(), "confusion": occ_unseen[lvl].hist.tolist()}
                                for lvl in range(n_levels) if seen_count[lvl] == n}
    res["det_protocols"] = {}
    for name in DET_PROTOCOLS:
        proto = res["det_protocols"][name] = {"kept_per_viewpoint": kept[name] / max(n, 1)}
        for t in DET_THRESHOLDS:
            r = det[name, t].compute()
            proto[f"map@{t}"], proto[f"mar@{t}"], proto[f"det_per_class@{t}"] = r["map"], r["mar"], r["per_class"]
    headline = res["det_protocols"][next(iter(DET_PROTOCOLS))]
    for t in DET_THRESHOLDS:
        for key in ("map", "mar", "det_per_class"):
            res[f"{key}@{t}"] = headline[f"{key}@{t}"]
    res["map"], res["mar"] = res["map@0.5"], res["mar@0.5"]
    # detection diagnostics: detections kept (score >= 0.05) and ground-truth boxes per viewpoint, and the share of
    # ground-truth boxes that some query's box overlaps at IoU > 0.25 whatever its score and class; with the
    # deformable head, the share of boxes that hold one of the reference points the queries start from
    res["det_kept_per_viewpoint"] = headline["kept_per_viewpoint"]
    res["det_gt_per_viewpoint"] = det_diag["gt"] / max(n, 1)
    res["det_localised@0.25"] = 100 * det_diag["localised"] / max(det_diag["gt"], 1)
    deformable = model.cfg.model.box_head == "deformable"
    res["det_seeded"] = 100 * det_diag["seeded"] / max(det_diag["gt"], 1) if deformable else None
    res.update(lay.compute())
    if confusion is not None:
        res["image_semantic"] = pixel_iou(confusion.cpu().numpy())
    res["samples"] = n
    res["zero_images"] = zero_images
    return res
