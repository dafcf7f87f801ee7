"""Train the VER environment encoder and its perception heads on a rendered dataset.

    python scripts/train_perception.py --config small --data OUT_OF_RENDER_DATASET --out runs/small [key=value ...]
    torchrun --nproc_per_node 2 scripts/train_perception.py --config tiny --data DS --out runs/ddp
    [--device auto|cpu|cuda] (train.amp=true: bf16 autocast on CUDA; train.workers=N: DataLoader workers)

Overrides are `key=value` (e.g. model.upsample=trilinear train.steps=500). Resumes from
OUT/checkpoint.pt when it exists (pass --fresh to start over).
"""
from __future__ import annotations

import argparse
import os
import sys

from ver_model.config import load_config
from ver_model.train.checkpoint import CheckpointError
from ver_model.train.device import end_distributed_run
from ver_model.train.perception import train
from ver_sim.dataset import DatasetError
from ver_sim.outputs import add_overwrite_flag, claim, command


@command
def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="small", help="tiny | small | paper | a YAML file")
    ap.add_argument("--data", required=True, help="folder of <scan>.h5 files from scripts/render_dataset.py")
    ap.add_argument("--out", required=True)
    ap.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint")
    ap.add_argument("--device", default="auto", help="auto, cpu or cuda[:i] (torchrun: each rank its LOCAL_RANK GPU)")
    add_overwrite_flag(ap)
    ap.add_argument("overrides", nargs="*", help="key=value")
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config, args.overrides)
        # one run per folder: under torchrun rank 0 holds the lock, the other ranks check the folder's kind
        out = claim(args.out, "perception run", args.overwrite, lock=True, writer=os.environ.get("RANK", "0") == "0")
        res = train(cfg, args.data, args.out, resume=not (args.fresh or out.replaced), device=args.device)
    except (DatasetError, CheckpointError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2)
    end_distributed_run()
    return res


def cli() -> None:
    """The console command `ver-train-perception`: main() with input errors as one line and exit code 2."""
    from ver_sim.cli import run

    run(main)


if __name__ == "__main__":
    cli()
