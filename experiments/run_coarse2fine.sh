#!/usr/bin/env bash
# The paper's coarse-to-fine ablation (table_coarse2fine) with the small config on procedural houses:
# deconvolution vs trilinear interpolation vs no coarse-to-fine, same data, same steps, then each
# evaluated on val_unseen. Needs the dataset of `experiments/make_perception_data.sh`.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
STEPS=${STEPS:-180}
for up in deconv trilinear none; do
  $PY scripts/train_perception.py --config small --data out/pdata/train --out out/runs/small_$up \
      model.upsample=$up train.steps=$STEPS train.time_limit_min=25
  $PY scripts/eval_perception.py --ckpt out/runs/small_$up/checkpoint.pt --data out/pdata/val_unseen \
      --out out/runs/small_$up/eval --name small_$up
done
