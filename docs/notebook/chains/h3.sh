#!/usr/bin/env bash
# out/h3.sh, reconstructed from docs/notebook/RESULTS.md, "Fewer views at the same 58 minutes: 12 and 18 of the 36
# (issue 11)" (2026-12-24). The notebook prints the three commands for H3 ("H2: heading_stride=2") and runs them as
# "`bash out/h3.sh`, `bash out/h2.sh`; RECIPE is F60's"; the scripts were never committed and are lost. This is a
# reconstruction from the notebook's text, not the original.
#
# H3: F60's recipe on 12 of the rig's 36 views (model.heading_stride=3: every third of its 12 headings at each of
# its 3 elevations; nothing new is rendered), 58 minutes by the clock (train.steps=2000 is never reached; the
# cosine follows the time limit), on the 36 training houses; then its best p_occ threshold on hold4 at 0.4 m
# (--level 1), written into a readout copy of the checkpoint, and its hold4 evaluation at that threshold.
# Rule 24 judged it on hold4: not taken (10.87 mIoU at 0.4 m), so val_unseen was not touched.
# RECIPE is experiments/run_perception.sh's of commit b3cf136 (F60's) without train.steps; the notebook's
# "--thresholds 0.3,0.35,...,0.7" is written out.
set -euo pipefail
cd "$(dirname "$0")/../../.."
RECIPE="model.depth_input=true model.depth_cue=true model.backbone_stride=4 model.image_semantic=true \
model.surface_lift=true model.det_seeds=heatmap model.colour_skip=true model.occupancy_split=true \
loss.class_weights=enet loss.enet_c=1.02 train.warmup=20 train.schedule=cosine"
R=out/runsH3/perception

python scripts/train_perception.py --config small --data out/pdata40p/train36 --out $R \
    $RECIPE model.heading_stride=3 train.steps=2000 train.time_limit_min=58
python scripts/fit_threshold.py --ckpt $R/checkpoint.pt --data out/pdata40p/hold4 \
    --thresholds 0.3,0.35,0.4,0.45,0.5,0.55,0.6,0.65,0.7 --level 1 --by-visibility --save-best $R/checkpoint_read.pt
python scripts/eval_perception.py --ckpt $R/checkpoint_read.pt --data out/pdata40p/hold4 \
    --out $R/eval_hold4
