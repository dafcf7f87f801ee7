#!/usr/bin/env bash
# Navigation, the learned-VER agent: a perception model (the `small` config with RGB-D input, the depth cue, stride-4
# feature maps and class-frequency weights, 877 steps of batch 2) exports the VER of every viewpoint; the full agent
# (volume state and episodic memory) trains on it on R2R (SAP, the `small` preset), 40 procedural training houses,
# 2285 updates by step, seed 0; scored on R2R val_unseen (6 houses, 306 instructions), and with its features zeroed.
#
# Expected (docs/results/navigation.md): SR 58.17 / SPL 54.49 / nDTW 65.55, SR 29.74 with the features zeroed.
# The perception model's own figures are a row of docs/results/perception.md.
# The row was made by the clock (perception 50 minutes, 877 steps; navigation 60 minutes, 2285 updates); this
# script runs those steps and updates by count.
# Time on 2 CPU cores: the benchmark 3-7 minutes, the renders 10-35 minutes, perception 50-60 minutes, the VER
# export 10 minutes, navigation 60-70 minutes, evaluation 2 minutes.
#
#   bash experiments/nav_learned_ver.sh
#   SMOKE=1 bash experiments/nav_learned_ver.sh        # the whole chain at tiny sizes, 3-5 minutes
#   FEATURES_ONLY=1 bash experiments/nav_learned_ver.sh  # the perception model and its VER, no navigation
source "$(dirname "$0")/lib.sh"
BENCH=${BENCH:-$(smoke out/smoke/bench out/bench/nav40)}
DATA=${DATA:-$(smoke out/smoke/data_all out/data/nav40_96)}
OUT=${OUT:-$(smoke out/smoke/nav_learned_ver out/experiments/nav_learned_ver)}
PERCEPTION_STEPS=${PERCEPTION_STEPS:-$(smoke 3 877)}
STEPS=${STEPS:-$(smoke 10 2285)}
RECIPE="model.depth_input=true model.depth_cue=true model.backbone_stride=4 loss.class_weights=frequency"
bench $BENCH
render $BENCH $DATA all
step "perception $OUT/perception ($PERCEPTION_STEPS steps)"
[ -f $OUT/perception/checkpoint.pt ] || $PY -m ver_cli.train_perception --config small --data $DATA/train \
    --out $OUT/perception $RECIPE train.warmup=20 train.schedule=cosine train.steps=$PERCEPTION_STEPS
step "the perception model on val_unseen, and with its images zeroed"
[ -f $OUT/perception/eval/perception_metrics.md ] || $PY -m ver_cli.eval_perception \
    --ckpt $OUT/perception/checkpoint.pt --data $DATA/val_unseen --out $OUT/perception/eval --zero-images \
    $(smoke "--limit 2" "")
for split in train val_unseen; do
  step "the VER of $split"
  [ -f $OUT/features/$split/export.json ] || $PY -m ver_cli.eval_perception --ckpt $OUT/perception/checkpoint.pt \
      --data $DATA/$split --out $OUT/features/$split --export-features
done
[ "${FEATURES_ONLY:-0}" = 1 ] && { step "done: the perception model and the VER of $OUT (FEATURES_ONLY=1)"; exit 0; }
step "navigation $OUT/navigation ($STEPS updates)"
[ -f $OUT/navigation/checkpoint.pt ] || $PY -m ver_cli.train_nav --data $BENCH --dataset r2r --tasks sap \
    --features $OUT/features/train --pretrain-steps $STEPS --steps 0 --seed 0 --out $OUT/navigation
nav_eval $BENCH $OUT/navigation $OUT/features/val_unseen ver
nav_eval $BENCH $OUT/navigation $OUT/features/val_unseen ver_zero_visual --zero-visual
step "done: $OUT/navigation/eval/metrics.md"
