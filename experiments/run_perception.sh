#!/usr/bin/env bash
# The general perception driver of the notebook (docs/notebook/RESULTS.md; the current recipe is experiments/perception_recipe.sh), on the navigation benchmark's houses
# (experiments/run_nav.sh step 1): render every viewpoint of train (16 houses) and val_unseen (6 houses) with
# the 36-view rig at 96x96 and every label; train `small` with RECIPE for MINUTES on train;
# evaluate on val_unseen (and with every image zeroed); export the VER of every viewpoint for navigation;
# then the coarse-to-fine ablation (trilinear, none) with the same recipe and budget.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
MINUTES=${MINUTES:-58}
# the recipe of RESULTS (issue 11, "Fewer views at the same 58 minutes", H2: F60's of "The split recipe at the
# issue's 60 minutes" read on 18 of the 36 views): RGB-D input, the depth cue, stride-4 maps, the 2D semantic head,
# the surface lift, the centre-heatmap box seeds, the colour skip, the split occupancy loss with ENet's weights
# (c = 1.02) over the occupied classes, every second heading of the rig (6 x 3 views, the whole horizon), warm-up
# and a cosine over the time limit. H2 itself trained on 36 of out/nav40p's 40 training houses (TRAIN_HOUSES=40
# BENCH=out/nav40p ...), the other 4 held out for choices; its readout threshold was chosen there
# (scripts/fit_threshold.py --save-best).
RECIPE=${RECIPE:-model.depth_input=true model.depth_cue=true model.backbone_stride=4 model.image_semantic=true model.surface_lift=true model.det_seeds=heatmap model.colour_skip=true model.occupancy_split=true loss.class_weights=enet loss.enet_c=1.02 model.heading_stride=2 train.warmup=20 train.schedule=cosine train.steps=100000}
BENCH=${BENCH:-out/nav10}
DATA=${DATA:-out/pdata10}
RUN=${RUN:-out/runs10/perception}
FEATURES=${FEATURES:-out/features10}
[ -f $BENCH/splits.json ] || $PY scripts/make_benchmark.py --out $BENCH --seed 7 --train-houses ${TRAIN_HOUSES:-16} --val-unseen-houses 6 \
    --test-houses 2 --paths-per-house 34
for split in train val_unseen; do
  $PY scripts/render_dataset.py --data $BENCH --split $split --out $DATA/$split --width 96 --height 96 --workers 2
done
train() {  # out folder, extra overrides
  $PY scripts/train_perception.py --config small --data $DATA/train --out $1 $RECIPE train.time_limit_min=$MINUTES "${@:2}" \
      > $1.log 2>&1
  $PY scripts/eval_perception.py --ckpt $1/checkpoint.pt --data $DATA/val_unseen --out $1/eval --zero-images
}
mkdir -p $(dirname $RUN)
[ -f $RUN/checkpoint.pt ] || train $RUN
for split in train val_unseen; do
  [ -f $FEATURES/$split/export.json ] || $PY scripts/eval_perception.py --ckpt $RUN/checkpoint.pt --data $DATA/$split \
      --out $FEATURES/$split --export-features
done
if [ -n "${ABLATION-1}" ]; then   # ABLATION= skips the coarse-to-fine ablation
  for up in trilinear none; do
    [ -f ${RUN}_$up/checkpoint.pt ] || train ${RUN}_$up model.upsample=$up
  done
fi
