#!/usr/bin/env bash
# Perception, the current recipe: the `small` config with RGB-D input, the depth cue, stride-4 maps, the 2D semantic
# head, the surface lift, centre-heatmap box seeds, the colour skip and the split occupancy loss (ENet's class
# weights over the occupied classes), reading 18 of the 36 views (every second heading); 1056 steps of batch 2 on
# 36 of the 40 training houses; the occupancy threshold chosen on the other 4; scored once on val_unseen
# (6 houses, 198 viewpoints), and with every image zeroed.
#
# Expected (docs/results/perception.md), IoU / mIoU: 0.8 m 54.87 / 14.75, 0.4 m 48.43 / 15.41, 0.2 m 37.35 / 14.68;
# mAP@0.25 23.39, mAP@0.5 7.13, layout 3D IoU 70.28; images zeroed, 0.4 m: 18.00 / 1.63.
# The row was made by the clock (58 minutes, 1056 steps); this script runs the 1056 steps by count.
# Time on 2 CPU cores: the benchmark 3-7 minutes, the renders 10-35 minutes, training 55-90 minutes (3.2-5 s a
# step), the threshold and the evaluation 10 minutes.
#
#   bash experiments/perception_recipe.sh
#   HEADING_STRIDE=1 STEPS=796 OUT=out/experiments/perception_36views bash experiments/perception_recipe.sh
#                                                      # the same recipe on all 36 views (the row below it)
#   SMOKE=1 bash experiments/perception_recipe.sh      # the whole chain at tiny sizes, 3-5 minutes
source "$(dirname "$0")/lib.sh"
BENCH=${BENCH:-$(smoke out/smoke/bench out/bench/nav40)}
DATA=${DATA:-$(smoke out/smoke/data out/data/nav40_96)}
OUT=${OUT:-$(smoke out/smoke/perception_recipe out/experiments/perception_recipe)}
STEPS=${STEPS:-$(smoke 3 1056)}
RECIPE="model.depth_input=true model.depth_cue=true model.backbone_stride=4 model.image_semantic=true \
model.surface_lift=true model.det_seeds=heatmap model.colour_skip=true model.occupancy_split=true \
loss.class_weights=enet loss.enet_c=1.02 model.heading_stride=${HEADING_STRIDE:-2}"
bench $BENCH
render $BENCH $DATA
hold_out $BENCH $DATA
step "training $OUT ($STEPS steps)"
[ -f $OUT/checkpoint.pt ] || $PY -m ver_cli.train_perception --config small --data $DATA/train36 --out $OUT \
    $RECIPE train.warmup=20 train.schedule=cosine train.steps=$STEPS
step "the occupancy threshold on the held-out training houses"
[ -f $OUT/checkpoint_read.pt ] || $PY -m ver_cli.fit_threshold --ckpt $OUT/checkpoint.pt --data $DATA/hold4 \
    --thresholds 0.3,0.35,0.4,0.45,0.5,0.55,0.6,0.65,0.7 --level 1 --save-best $OUT/checkpoint_read.pt \
    --out $OUT/threshold_hold4.json
step "val_unseen, once"
[ -f $OUT/eval/perception_metrics.md ] || $PY -m ver_cli.eval_perception --ckpt $OUT/checkpoint_read.pt \
    --data $DATA/val_unseen --out $OUT/eval --zero-images
step "done: $OUT/eval/perception_metrics.md"
