#!/usr/bin/env bash
# out/trainF.sh, reconstructed from docs/notebook/RESULTS.md, "Occupancy and class in two terms: the split loss
# names windows, sofas and plants in the volume at equal IoU (issue 11)" (2026-12-22). The notebook: "Every arm is
# C422's command (the heatmap recipe with the colour skip ...) with `train.steps=422`, seed 0, on
# `out/pdata40p/train36`, and" F422's overrides "(`bash out/trainF.sh`)"; the script was never committed and
# is lost. This is a reconstruction from the notebook's text, not the original.
#
# F422: the split occupancy loss (occupied against empty, then the class among the occupied) with ENet's c = 1.02
# over the occupied classes; taken under rule 9 at P = 0.45, then valF.sh.
# Then the section's two held-out commands ("Then ..."): the hold4 evaluation at the model's own decision (rule 8)
# and the threshold sweep (rule 9; the notebook wrote rule 9 after the hold4 figures and before any sweep, so the
# sweep may have been run apart from this chain). out/runsF422 is the notebook's;
# the sweep's text file is the notebook's ("full sweeps in out/runs*/perception/thr_hold4.txt"), its being
# stdout is inferred.
set -euo pipefail
cd "$(dirname "$0")/../../.."
C422="model.depth_input=true model.depth_cue=true model.backbone_stride=4 model.image_semantic=true \
model.surface_lift=true train.warmup=20 train.schedule=cosine loss.class_weights=enet loss.enet_c=1.1 \
train.steps=422 train.time_limit_min=0 model.det_seeds=heatmap model.colour_skip=true"
R=out/runsF422/perception

python scripts/train_perception.py --config small --data out/pdata40p/train36 --out $R $C422 \
    loss.enet_c=1.02 model.occupancy_split=true
python scripts/eval_perception.py --ckpt $R/checkpoint.pt --data out/pdata40p/hold4 --out $R/eval_hold4
python scripts/fit_threshold.py --ckpt $R/checkpoint.pt --data out/pdata40p/hold4 \
    --thresholds 0.2,0.25,0.3,0.35,0.4,0.45,0.5 > $R/thr_hold4.txt
