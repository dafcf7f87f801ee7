"""Navigation agent throughput: decisions per second for training (DAgger: a teacher-forced and a sampled
rollout, loss, backward, step) and for closed-loop evaluation, at several batch sizes, in one run.

    python benchmarks/bench_nav.py [--batches 1,8,32] [--device cpu|cuda] [--seconds 40] [--dim 64 --layers 2]
        [--channels 64] [--no-volume-state] [--threads 0]

Each (mode, B) runs in a fresh process (peak memory is per process: max RSS on the CPU, torch's peak
allocation on CUDA) on a procedural benchmark of 2 houses with random VER features of the exported
shape (64 x 4 x 15 x 15; `--channels 17` is the oracle VER's); `--no-volume-state` measures the agent of
the oracle recipe (docs/notebook/RESULTS.md) instead of the full model; a decision is one agent step of one episode. B = 1 is the per-episode
behaviour of the batch-1 code this replaced.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def prepare(root: Path, channels: int) -> None:
    import h5py
    import numpy as np

    from ver_cli import make_benchmark
    from ver_sim.env import VLNEnv

    if not (root / "splits.json").exists():
        make_benchmark.main(["--out", str(root), "--seed", "5", "--train-houses", "2", "--val-unseen-houses", "1",
                             "--test-houses", "0", "--paths-per-house", "24"])
    feats = root / "feats"
    feats.mkdir(exist_ok=True)
    env = VLNEnv(root, "r2r", "train", obs_mode="graph")
    rng = np.random.default_rng(0)
    for scan in sorted({e.scan for e in env.episodes}):
        with h5py.File(feats / f"{scan}.h5", "w") as f:
            for v in env.graph(scan).viewpoints:
                f[v] = rng.normal(size=(channels, 4, 15, 15)).astype(np.float32)


def worker(args) -> dict:
    import numpy as np
    import torch

    from ver_model.agent import AgentConfig, VERAgent
    from ver_model.train.closed_loop import ClosedLoopVER
    from ver_model.train.navigation import LossConfig, action_total, autocast, resolve_device, rollout
    from ver_sim.env import VLNEnv
    from ver_sim.vector_env import VectorVLNEnv

    dev = resolve_device(args.device)
    if args.threads:
        torch.set_num_threads(args.threads)
    root = Path(args.root)
    env = VLNEnv(root, "r2r", "train", obs_mode="features", features=root / "feats")
    torch.manual_seed(0)
    agent = VERAgent(AgentConfig(dim=args.dim, feat_dim=args.channels, vocab_size=len(env.vocab), state_layers=args.layers,
                                 global_layers=args.layers, text_layers=args.layers, heads=4,
                                 use_volume_state=not args.no_volume_state)).to(dev)
    venv = VectorVLNEnv(env, args.batch)
    rng = np.random.default_rng(0)
    n = len(env.episodes)
    decisions, t0, runs = 0, None, 0
    sync = (lambda: torch.cuda.synchronize()) if dev.type == "cuda" else (lambda: None)
    if args.mode == "train":
        opt = torch.optim.AdamW(agent.parameters(), lr=1e-4)
        agent.train()
        gen = torch.Generator().manual_seed(0)
        while True:
            idx = rng.integers(n, size=args.batch).tolist()
            tf = rollout(agent, venv, idx, "teacher", LossConfig(), amp=args.amp)[0]
            sf = rollout(agent, venv, idx, "sample", LossConfig(), generator=gen, amp=args.amp)[0]
            loss = 0.25 * action_total(tf) + action_total(sf)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sync()
            runs += 1
            if t0 is None:                       # the first update warms up (allocations, kernels)
                t0 = time.perf_counter()
                continue
            decisions += tf.decisions + sf.decisions
            if time.perf_counter() - t0 > args.seconds:
                break
    else:
        agent.eval()
        while True:
            start = int(rng.integers(n))
            order = [(start + k) % n for k in range(n)]
            env.episodes = [env.episodes[i] for i in order]
            runner = ClosedLoopVER(agent, venv, amp=args.amp)
            limit = max(args.batch * 2, 8)
            with autocast(dev, args.amp):
                res = runner.run(limit=limit, desc="eval")
            sync()
            runs += 1
            if t0 is None:
                t0 = time.perf_counter()
                continue
            decisions += runner.decisions
            if time.perf_counter() - t0 > args.seconds:
                break
    wall = time.perf_counter() - t0
    peak = (torch.cuda.max_memory_allocated() / 2**20 if dev.type == "cuda"
            else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    return {"mode": args.mode, "batch": args.batch, "decisions_per_s": decisions / wall, "decisions": decisions,
            "seconds": wall, "peak_mb": peak, "device": str(dev), "peak_kind": "cuda allocated" if dev.type == "cuda" else "max RSS"}


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", default="1,8,32")
    ap.add_argument("--modes", default="train,eval")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--amp", action="store_true")
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--dim", type=int, default=64)
    ap.add_argument("--layers", type=int, default=2)
    ap.add_argument("--channels", type=int, default=64)
    ap.add_argument("--no-volume-state", action="store_true", help="the agent without the volume-state MLT")
    ap.add_argument("--threads", type=int, default=0, help="torch threads per worker (0: torch's default)")
    ap.add_argument("--root", help="benchmark folder (default: a temporary one)")
    ap.add_argument("--prepare-only", action="store_true",
                    help="write the benchmark folder --root and its random features, then stop (gpu_checks.sh prepare)")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--mode", help=argparse.SUPPRESS)
    ap.add_argument("--batch", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args)))
        return []
    if args.prepare_only:
        if not args.root:
            ap.error("--prepare-only needs --root")
        prepare(Path(args.root), args.channels)
        return []
    tmp = None
    if not args.root:
        tmp = tempfile.TemporaryDirectory()
        args.root = tmp.name
    prepare(Path(args.root), args.channels)
    rows = []
    for mode in args.modes.split(","):
        for b in [int(x) for x in args.batches.split(",")]:
            cmd = ([sys.executable, __file__, "--worker", "--mode", mode, "--batch", str(b), "--root", args.root,
                   "--device", args.device, "--seconds", str(args.seconds), "--dim", str(args.dim),
                   "--layers", str(args.layers), "--channels", str(args.channels), "--threads", str(args.threads)]
                   + (["--amp"] if args.amp else []) + (["--no-volume-state"] if args.no_volume_state else []))
            r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
            if r.returncode:
                raise SystemExit(r.stderr[-3000:])
            rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
            print(json.dumps(rows[-1]), flush=True)
    print(f"\n| mode | B | decisions/s | x B=1 | peak memory ({rows[0]['peak_kind']}, MB) |\n|---|---|---|---|---|")
    base = {m: next(r["decisions_per_s"] for r in rows if r["mode"] == m) for m in {r["mode"] for r in rows}}
    for r in rows:
        print(f"| {r['mode']} | {r['batch']} | {r['decisions_per_s']:.1f} | {r['decisions_per_s'] / base[r['mode']]:.1f}x "
              f"| {r['peak_mb']:.0f} |")
    print(f"device {rows[0]['device']}, D = {args.dim}, {args.layers}-layer MLTs, features {args.channels}x4x15x15"
          + (", no volume state" if args.no_volume_state else ""))
    return rows


if __name__ == "__main__":
    from ver_sim.cli import run      # input errors (a --device the machine lacks): one line, exit 2

    run(main)
