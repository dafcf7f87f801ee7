"""CVA against dense cross-attention, and the forward cost of the tiny, small and paper configs.

    python benchmarks/bench_cva.py [--views 36] [--feat 12] [--dim 64] [--shapes 4x15x15,8x30x30] [--repeats 2]
        [--cva-offsets query|group]

1. The same volume queries and the same 2D features of V views (B, V, C, h, w): our cross-view
   deformable attention (each query samples S points per head in the views it hits) against dense
   cross-attention over all pixels of all views (nn.MultiheadAttention, queries x V*h*w keys), the
   paper's reason for deformable attention (§3.1). Forward + backward: the first call, then the
   median of --repeats more; memory as the resident peak above the process before the layer ran (all
   calls; glibc's retained heap included) and as the peak of live heap memory in one more call
   (ver_model/profiling.py: what the layer holds, the CPU's max_memory_allocated). Each variant
   runs in a fresh process so that its peaks are its own.
2. Forward time and peak memory of VERPerception for the tiny, small and paper configs on one
   viewpoint (batch 1), each in a fresh process.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time


def _child(kind: str, views: int, feat: int, dim: int, size: int, repeats: int = 2) -> dict:
    import numpy as np
    import torch

    from ver_model.cva import CrossViewAttention, project, volume_frame_extrinsics
    from ver_model.encoder import cell_centres
    from ver_sim import geometry

    torch.manual_seed(0)
    heads, elevs = geometry.view_angles(views // 3 if views >= 3 else views, tuple(np.deg2rad([-30, 0, 30][: min(3, views)])))
    k = geometry.intrinsic_from_vfov(feat * 8, feat * 8, np.deg2rad(60))
    m = geometry.camera_matrices(np.zeros(3), heads, elevs, k)
    K = torch.tensor(m["intrinsic_cv"], dtype=torch.float32)[None]
    E = torch.tensor(m["extrinsic_cv"], dtype=torch.float32)[None]
    t0 = time.perf_counter()
    if kind.split(":")[0] in ("cva", "dense"):
        from ver_model.profiling import LivePeak, available

        kind, shape, *mode = kind.split(":")
        ref = cell_centres(tuple(int(x) for x in shape.split("x")), (-6, -6, -1.5), (6, 6, 2.0))
        q = torch.randn(1, ref.shape[0], dim, requires_grad=True)
        # both layers start from the backbone's (B, V, C, h, w) maps: each lays them out as it needs inside the
        # measured call (dense attention's key/value tokens are a copy of them, the CVA reads them in place)
        feats = torch.randn(1, len(heads), dim, feat, feat, requires_grad=True)
        if kind == "cva":
            uv, mask = project(ref, K, volume_frame_extrinsics(E, torch.zeros(1, 3)), (feat * 8, feat * 8))
            layer = CrossViewAttention(dim, heads=8, points=6, offsets=mode[0] if mode else "query")

            def call():
                layer(q, None, feats, uv, mask).sum().backward()
        else:
            layer = torch.nn.MultiheadAttention(dim, 8, batch_first=True)

            def call():
                kv = feats.permute(0, 1, 3, 4, 2).reshape(1, -1, dim)
                layer(q, kv, kv, need_weights=False)[0].sum().backward()
        base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        t0 = time.perf_counter()
        call()                                   # the first call: thread pool, first touch of fresh pages
        first = time.perf_counter() - t0
        first_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - base
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            call()
            times.append(time.perf_counter() - t0)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        live = None
        if available():                          # one more call, slower under the dispatch mode: memory only
            with LivePeak() as p:
                call()
            live = p.peak_bytes / 2 ** 20
        return {"time_s": float(np.median(times)), "first_call_s": first, "peak_rss_mb": peak,
                "layer_peak_mb": peak - base, "first_call_layer_peak_mb": first_peak, "live_peak_mb": live}
    else:
        from ver_model.config import load_config
        from ver_model.perception import VERPerception

        cfg = load_config(kind)
        model = VERPerception(cfg).eval()
        v = len(heads)
        b = {"rgb": torch.randint(0, 255, (1, v, size, size, 3), dtype=torch.uint8),
             "intrinsic_cv": torch.tensor(geometry.intrinsic_from_vfov(size, size, np.deg2rad(60)), dtype=torch.float32).expand(1, v, 3, 3),
             "extrinsic_cv": E, "position": torch.zeros(1, 3)}
        t0 = time.perf_counter()
        with torch.no_grad():
            model(b)
    dt = time.perf_counter() - t0
    return {"time_s": dt, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def run(kind, *args, timeout=1800) -> dict:
    r = subprocess.run([sys.executable, __file__, "--child", kind, *map(str, args)], capture_output=True, text=True,
                       timeout=timeout)
    if r.returncode != 0:
        return {"error": (r.stderr.strip().splitlines() or ["killed"])[-1][:200]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None) -> None:
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--child":
        kind, views, feat, dim, size, repeats = sys.argv[2], *map(int, sys.argv[3:8])
        print(json.dumps(_child(kind, views, feat, dim, size, repeats)))
        return
    ap = argparse.ArgumentParser()
    ap.add_argument("--views", type=int, default=36)
    ap.add_argument("--feat", type=int, default=12, help="feature map side (96 px images at stride 8)")
    ap.add_argument("--dim", type=int, default=64)
    ap.add_argument("--configs", default="tiny,small,paper")
    ap.add_argument("--size", type=int, default=96, help="image side for the config forward passes")
    ap.add_argument("--shapes", default="4x15x15,8x30x30,16x60x60", help="query grids to compare")
    ap.add_argument("--repeats", type=int, default=2, help="timed calls after the first (median)")
    ap.add_argument("--only", choices=["cva", "dense"], help="run one of the two layers (e.g. the CVA of another commit)")
    ap.add_argument("--cva-offsets", default="query", choices=["query", "group"],
                    help="the CVA's offsets and weights once per query or again in every group (model.cva_offsets)")
    args = ap.parse_args(argv)
    for shape in args.shapes.split(","):
        skip = {"error": "not run (--only)"}
        cva = run(f"cva:{shape}:{args.cva_offsets}", args.views, args.feat, args.dim, args.size, args.repeats) if args.only != "dense" else skip
        dense = run("dense:" + shape, args.views, args.feat, args.dim, args.size, args.repeats) if args.only != "cva" else skip
        print(f"{shape} queries, {args.views} views of {args.feat}x{args.feat} features, dim {args.dim}, forward + backward:")
        print(f"  CVA   {cva}")
        print(f"  dense {dense}")
        if "error" not in cva and "error" not in dense:
            live = (f", live tensors {dense['live_peak_mb']:.0f} MB vs {cva['live_peak_mb']:.0f} MB = "
                    f"{dense['live_peak_mb'] / max(cva['live_peak_mb'], 1):.2f}x") if cva["live_peak_mb"] else ""
            print(f"  dense / CVA: time {dense['time_s'] / cva['time_s']:.1f}x (median of {args.repeats} calls after the first; "
                  f"first calls {dense['first_call_s'] / cva['first_call_s']:.1f}x); "
                  f"the layer's resident peak (max RSS above the process before it, all calls) {dense['layer_peak_mb']:.0f} MB vs "
                  f"{cva['layer_peak_mb']:.0f} MB = {dense['layer_peak_mb'] / max(cva['layer_peak_mb'], 1):.2f}x" + live)
    for name in filter(None, args.configs.split(",")):
        print(f"forward of {name} ({args.views} views at {args.size}x{args.size}, batch 1): "
              f"{run(name, args.views, args.feat, args.dim, args.size, args.repeats)}")


if __name__ == "__main__":
    main()
