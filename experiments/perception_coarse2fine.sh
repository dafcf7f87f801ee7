#!/usr/bin/env bash
# Perception, the paper's coarse-to-fine ablation (its Table of up-sampling operations): the recipe of
# perception_recipe.sh on all 36 views, 300 steps of batch 2 each, once per `model.upsample` (deconv, the paper's;
# trilinear; none), seed 0, on 36 training houses; each scored once on val_unseen at the occupancy threshold 0.5.
#
# Expected (docs/results/perception.md), IoU / mIoU at 0.4 m: deconv 43.41 / 9.58, trilinear 35.90 / 8.34,
# none 39.90 / 7.89; at 0.2 m: deconv 27.47 / 6.70, trilinear 24.48 / 5.96, none 32.30 / 7.05.
# Time on 2 CPU cores: the benchmark and renders as perception_recipe.sh, then 27-42 minutes of training per arm.
#
#   bash experiments/perception_coarse2fine.sh
#   SMOKE=1 bash experiments/perception_coarse2fine.sh
source "$(dirname "$0")/lib.sh"
BENCH=${BENCH:-$(smoke out/smoke/bench out/bench/nav40)}
DATA=${DATA:-$(smoke out/smoke/data out/data/nav40_96)}
OUT=${OUT:-$(smoke out/smoke/perception_coarse2fine out/experiments/perception_coarse2fine)}
STEPS=${STEPS:-$(smoke 2 300)}
RECIPE="model.depth_input=true model.depth_cue=true model.backbone_stride=4 model.image_semantic=true \
model.surface_lift=true model.det_seeds=heatmap model.colour_skip=true model.occupancy_split=true \
loss.class_weights=enet loss.enet_c=1.02"
bench $BENCH
render $BENCH $DATA
hold_out $BENCH $DATA
for up in none trilinear deconv; do
  step "model.upsample=$up ($STEPS steps)"
  [ -f $OUT/$up/checkpoint.pt ] || $PY -m ver_cli.train_perception --config small --data $DATA/train36 \
      --out $OUT/$up $RECIPE model.upsample=$up train.warmup=20 train.schedule=cosine train.steps=$STEPS
  [ -f $OUT/$up/eval/perception_metrics.md ] || $PY -m ver_cli.eval_perception --ckpt $OUT/$up/checkpoint.pt \
      --data $DATA/val_unseen --out $OUT/$up/eval --name $up
done
step "done: $OUT/*/eval/perception_metrics.md"
