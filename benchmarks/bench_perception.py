"""Perception throughput: training and evaluation samples per second per config and device, with peak memory.

    python benchmarks/bench_perception.py [--configs tiny,small] [--device cpu|cuda] [--batch 2] [--steps 4]
        [--paper-eval]   (also one forward of the paper config: minutes and ~20 GB on a CPU)

Synthetic viewpoints (--views views, 36 by default, at --size, random pictures, depth and pixel classes, labels of
the config's levels, three boxes) so that no dataset is needed; each (config, mode) runs in a fresh process so that
its peak memory is its own (max RSS on the CPU, torch's peak allocation on CUDA). The first step is a warm-up
and is not timed.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time


def _batch(cfg, b: int, size: int, views: int, device):
    import numpy as np
    import torch

    from ver_model.encoder import level_shapes
    from ver_sim import geometry

    heads, elevs = geometry.view_angles(views // 3, tuple(np.deg2rad([-30.0, 0.0, 30.0])))
    k = geometry.intrinsic_from_vfov(size, size, np.deg2rad(60))
    m = geometry.camera_matrices(np.zeros(3), heads, elevs, k)
    t = lambda a: torch.tensor(a, dtype=torch.float32)[None].expand(b, *a.shape).contiguous()   # noqa: E731
    occ = [torch.randint(0, 17, (b, *s)) for s in level_shapes(cfg.model)]
    boxes = torch.tensor([[1.0, 2.0, -1.0, 1.0, 0.8, 0.7, 0.2], [-2.0, 1.0, -1.2, 2.0, 1.5, 0.5, 0.0],
                          [0.5, -2.0, -0.8, 0.6, 0.6, 1.0, 1.0]])
    batch = {"rgb": torch.randint(0, 255, (b, views, size, size, 3), dtype=torch.uint8), "intrinsic_cv": t(m["intrinsic_cv"]),
             "extrinsic_cv": t(m["extrinsic_cv"]), "position": torch.zeros(b, 3), "depth": torch.rand(b, views, size, size) * 5,
             "semantic": torch.randint(0, 17, (b, views, size, size), dtype=torch.uint8),
             "occupancy": occ, "targets": [(torch.tensor([0, 3, 5]), boxes)] * b,
             "layout": torch.tensor([[0.5, 0.3, 0.0, 4.0, 3.5, 2.8, 0.0]] * b), "layout_valid": torch.ones(b, dtype=torch.bool),
             "ids": [str(i) for i in range(b)]}
    from ver_model.data import to_device

    return to_device(batch, device)


def worker(args) -> dict:
    import torch

    from ver_model.config import load_config
    from ver_model.perception import VERPerception
    from ver_model.train.device import autocast, resolve_device

    dev = resolve_device(args.device)
    cfg = load_config(args.config, args.overrides)
    torch.manual_seed(0)
    model = VERPerception(cfg).to(dev)
    b = args.batch if args.mode == "train" else 1
    batch = _batch(cfg, b, args.size, args.views, dev)
    sync = (lambda: torch.cuda.synchronize()) if dev.type == "cuda" else (lambda: None)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    times = []
    for i in range(args.steps + 1):
        t0 = time.perf_counter()
        if args.mode == "train":
            model.train()
            with autocast(dev, args.amp):
                loss, _ = model.loss(model(batch), batch)
            opt.zero_grad()
            loss.backward()
            opt.step()
        else:
            model.eval()
            with torch.no_grad(), autocast(dev, args.amp):
                model(batch)
        sync()
        if i:
            times.append(time.perf_counter() - t0)
    peak = (torch.cuda.max_memory_allocated() / 2**20 if dev.type == "cuda"
            else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    return {"config": args.config, "mode": args.mode, "batch": b, "samples_per_s": b * len(times) / sum(times),
            "s_per_step": sum(times) / len(times), "peak_mb": peak, "device": str(dev),
            "params": sum(p.numel() for p in model.parameters())}


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--configs", default="tiny,small")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--amp", action="store_true")
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--views", type=int, default=36)
    ap.add_argument("--paper-eval", action="store_true")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--config", help=argparse.SUPPRESS)
    ap.add_argument("--mode", help=argparse.SUPPRESS)
    ap.add_argument("overrides", nargs="*", help="key=value for every config (e.g. model.depth_input=true)")
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args)))
        return []
    jobs = [(c, m) for c in args.configs.split(",") if c for m in ("train", "eval")]
    if args.paper_eval:
        jobs.append(("paper", "eval"))
    rows = []
    for c, m in jobs:
        cmd = [sys.executable, __file__, "--worker", "--config", c, "--mode", m, "--device", args.device,
               "--batch", str(args.batch), "--steps", str(args.steps if c != "paper" else 1), "--size", str(args.size),
               "--views", str(args.views), *(["--amp"] if args.amp else []), *args.overrides]
        r = subprocess.run(cmd, capture_output=True, text=True)
        row = json.loads(r.stdout.strip().splitlines()[-1]) if r.returncode == 0 else {
            "config": c, "mode": m, "error": (r.stderr.strip().splitlines() or ["killed"])[-1][:200]}
        rows.append(row)
        print(json.dumps(row), flush=True)
    print("\n| config | mode | batch | samples/s | s/step | peak memory (MB) | parameters |\n|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['config']} | {r['mode']} | - | error: {r['error']} | | | |")
        else:
            print(f"| {r['config']} | {r['mode']} | {r['batch']} | {r['samples_per_s']:.2f} | {r['s_per_step']:.2f} | "
                  f"{r['peak_mb']:.0f} | {r['params']:,} |")
    print(f"device {args.device}, {args.views} views at {args.size}x{args.size}; overrides {args.overrides or 'none'}")
    return rows


if __name__ == "__main__":
    from ver_sim.cli import run      # input errors (a --device the machine lacks): one line, exit 2

    run(main)
