#!/usr/bin/env bash
# The navigation agent on procedural houses: VER features exported from the small perception model
# (deconv), DAgger training on train, closed-loop evaluation on val_unseen against the random and
# shortest-path agents and the same agent with its features zeroed. Needs run_coarse2fine.sh first.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
STEPS=${STEPS:-60}
CKPT=out/runs/small_deconv/checkpoint.pt
for split in train val_unseen; do
  [ -d out/features/$split ] || $PY scripts/eval_perception.py --ckpt $CKPT --data out/pdata/$split --out out/features/$split --export-features
done
$PY scripts/train_nav.py --data out/pbench --split train --features out/features/train --out out/runs/nav_full --steps $STEPS --batch 8 --lr 5e-4
$PY scripts/evaluate.py --data out/pbench --split val_unseen --agent ver random shortest --ckpt out/runs/nav_full/checkpoint.pt \
    --features out/features/val_unseen --out out/runs/nav_full/eval
$PY scripts/evaluate.py --data out/pbench --split val_unseen --agent ver --zero-visual --ckpt out/runs/nav_full/checkpoint.pt \
    --features out/features/val_unseen --out out/runs/nav_full/eval_zero
