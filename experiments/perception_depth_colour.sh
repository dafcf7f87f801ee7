#!/usr/bin/env bash
# Perception, the baseline without learning: every pixel classed by its colour (the majority class of its RGB bin,
# 32 bins a channel, fitted on every 4th viewpoint of 36 training houses) and placed by the rendered depth, the
# visible surfaces voxelised into each grid; scored on val_unseen (6 houses, 198 viewpoints) against the amodal
# labels, as the learned models are.
#
# Expected (docs/results/perception.md), IoU / mIoU: 0.8 m 47.63 / 14.83, 0.4 m 41.06 / 13.64, 0.2 m 33.22 / 12.20;
# observed cells at 0.4 m 89.90 / 26.80; wall 34.0 at 0.4 m.
# Time on 2 CPU cores: the benchmark 3-7 minutes, the renders 10-35 minutes, the fit and the scoring 10 minutes.
#
#   bash experiments/perception_depth_colour.sh
#   SMOKE=1 bash experiments/perception_depth_colour.sh
source "$(dirname "$0")/lib.sh"
BENCH=${BENCH:-$(smoke out/smoke/bench out/bench/nav40)}
DATA=${DATA:-$(smoke out/smoke/data out/data/nav40_96)}
OUT=${OUT:-$(smoke out/smoke/perception_depth_colour out/experiments/perception_depth_colour)}
bench $BENCH
render $BENCH $DATA
hold_out $BENCH $DATA
step "depth and the colour rule on val_unseen"
mkdir -p $OUT
[ -f $OUT/depth_colour.json ] || $PY diagnostics/depth_baseline.py --data $DATA/val_unseen \
    --colour-fit $DATA/train36 --bins 32 --every $(smoke 1 4) --out $OUT/depth_colour.json | tee $OUT/depth_colour.md
step "done: $OUT/depth_colour.md"
