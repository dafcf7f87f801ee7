"""Volume state estimation: height-aware groups (Eq. 5) against one transformer over all X*Y*Z tokens
(Eq. 3), and env steps/s in `features` against `rgbd` mode.

    python benchmarks/bench_state.py [--reps 3] [--data out/nbench --features out/features/val_unseen]

1. VolumeStateEstimator forward + backward on one viewpoint with an 80-word instruction, at the
   paper's sizes (D = 768, 4-layer MLT, 8 heads, 15x15x4 cells) and at `small` (D = 64, 2 layers,
   4 heads): time (median of --reps) and peak resident memory, each variant in a fresh process, and
   the ratios flat / groups (the paper's reason for the groups, §3.2).
2. Env steps per second with random legal actions, `features` mode (an HDF5 feature cache) against
   `rgbd` mode (SAPIEN renders the rig at every step), on the same episodes.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

SIZES = {"small": dict(dim=64, layers=2, heads=4), "paper": dict(dim=768, layers=4, heads=8)}


def _child(size: str, groups: bool, reps: int, volume: str = "4x15x15") -> dict:
    import torch

    from ver_model.state import VolumeStateEstimator

    torch.manual_seed(0)
    torch.set_num_threads(2)
    s = SIZES[size]
    shape = tuple(int(v) for v in volume.split("x"))
    est = VolumeStateEstimator(s["dim"], s["layers"], s["heads"], dropout=0.0, height_groups=groups, volume_shape=shape)
    text = torch.randn(1, 80, s["dim"])
    mask = torch.ones(1, 80, dtype=torch.bool)
    vol = torch.randn(1, s["dim"], *shape)
    times = []
    for _ in range(reps + 1):                       # the first is a warm-up
        t0 = time.perf_counter()
        logits, out = est(text, mask, vol)
        (logits.sum() + out.sum()).backward()
        times.append(time.perf_counter() - t0)
    times = sorted(times[1:])
    return {"time_s": times[len(times) // 2], "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def _run(*args) -> dict:
    r = subprocess.run([sys.executable, __file__, "--child", *map(str, args)], capture_output=True, text=True, timeout=1800)
    if r.returncode != 0:
        return {"error": (r.stderr.strip().splitlines() or ["killed"])[-1][:200]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def env_rate(data: str, mode: str, features: str | None, episodes: int, seed: int = 0) -> float:
    import numpy as np

    from ver_sim.env import VLNEnv

    env = VLNEnv(data, "r2r", "val_unseen", obs_mode=mode, features=features)
    rng = np.random.default_rng(seed)
    env.reset(options={"episode": 0})                 # loads the scene (and the renderer) outside the timing
    steps, t0 = 0, time.perf_counter()
    for i in range(episodes):
        obs, _ = env.reset(options={"episode": i % len(env.episodes)})
        for _ in range(5):
            c = obs["candidates"]
            a = int(rng.choice(c["node"][c["mask"] == 1])) + 1
            obs, _, term, trunc, _ = env.step(a)
            steps += 1
            if term or trunc:
                break
    dt = time.perf_counter() - t0
    env.close()
    return steps / dt


def main(argv=None) -> None:
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--child":
        print(json.dumps(_child(sys.argv[2], sys.argv[3] == "groups", int(sys.argv[4]), sys.argv[5])))
        return
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--data", default="out/nbench")
    ap.add_argument("--features", default="out/features/val_unseen")
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--volumes", default="4x15x15,8x30x30", help="Z x Y x X volumes to try (the paper's is 4x15x15)")
    args = ap.parse_args(argv)
    print("| size | volume | variant | fwd+bwd s | peak RSS MB |\n|---|---|---|---|---|")
    res = {}
    keys = [(size, vol) for vol in args.volumes.split(",") for size in SIZES]
    for size, vol in keys:
        for var in ("groups", "flat"):
            r = res[(size, vol, var)] = _run(size, var, args.reps, vol)
            print(f"| {size} | {vol} | {var} | {r.get('time_s', float('nan')):.3f} | {r.get('peak_rss_mb', float('nan')):.0f} | {r.get('error', '')}")
    for size, vol in keys:
        g, f = res[(size, vol, "groups")], res[(size, vol, "flat")]
        if "error" not in g and "error" not in f:
            print(f"{size} {vol}: flat / groups time {f['time_s'] / g['time_s']:.2f}x, peak RSS {f['peak_rss_mb'] / g['peak_rss_mb']:.2f}x")
    from pathlib import Path

    if Path(args.data, "R2R").is_dir() and Path(args.features).is_dir():
        fr = env_rate(args.data, "features", args.features, args.episodes)
        rr = env_rate(args.data, "rgbd", None, args.episodes)
        print(f"env steps/s: features {fr:.1f}, rgbd {rr:.2f} (features / rgbd {fr / rr:.0f}x)")
    else:
        print(f"env rates skipped: no {args.data}/R2R or {args.features} (run experiments/run_nav.sh first)")


if __name__ == "__main__":
    main()
