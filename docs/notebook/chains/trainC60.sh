#!/usr/bin/env bash
# out/trainC60.sh, reconstructed from docs/notebook/RESULTS.md, "The split recipe at the issue's 60 minutes: five object
# classes, mAP@0.25 19.8, zeroing the images costs 13.2 mIoU points (issue 11)" (2026-12-22), subsection "The joint
# loss at the same 58 minutes". The notebook: "C60 is C422's command (the joint focal loss, ENet c = 1.1) at F60's
# budget (`train.steps=840 train.time_limit_min=58`, `bash out/trainC60.sh`; the time limit ended it at step 783),
# read at its own argmax on hold4 only, a control and not a candidate"; the script was never committed and is lost.
# This is a reconstruction from the notebook's text, not the original.
#
# Rule 13 compared it with F60. The folder name out/runsC60 and the evaluation's folder are inferred.
set -euo pipefail
cd "$(dirname "$0")/../../.."
C422="model.depth_input=true model.depth_cue=true model.backbone_stride=4 model.image_semantic=true \
model.surface_lift=true train.warmup=20 train.schedule=cosine loss.class_weights=enet loss.enet_c=1.1 \
train.steps=422 train.time_limit_min=0 model.det_seeds=heatmap model.colour_skip=true"
R=out/runsC60/perception

python scripts/train_perception.py --config small --data out/pdata40p/train36 --out $R $C422 \
    train.steps=840 train.time_limit_min=58
python scripts/eval_perception.py --ckpt $R/checkpoint.pt --data out/pdata40p/hold4 --out $R/eval_hold4
