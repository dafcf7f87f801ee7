#!/usr/bin/env bash
# out/trainF60.sh, reconstructed from docs/notebook/RESULTS.md, "The split recipe at the issue's 60 minutes: five object
# classes, mAP@0.25 19.8, zeroing the images costs 13.2 mIoU points (issue 11)" (2026-12-22). The notebook: "F60:
# F422's command with `train.steps=840 train.time_limit_min=58` (`bash out/trainF60.sh`): the time limit ended it at
# step 796 of batch 2 ... Then `eval_perception.py` and `diag_threshold.py --thresholds 0.3,0.35,0.4,0.45,0.5` on
# hold4"; the script was never committed and is lost. This is a reconstruction from the notebook's text, not the
# original.
#
# F60 was the perception recipe from rule 11 (2026-12-22) to rule 25 (2026-12-24); its overrides are
# experiments/run_perception.sh's RECIPE of commit b3cf136 (written here, as the notebook does, as C422's command
# with F422's and then F60's overrides after it: a later key=value wins). The two hold4 commands after the training
# are the section's "Then"; their output folders are inferred. Rule 11 judged F60 on them; valF60.sh is its
# val_unseen evaluation.
set -euo pipefail
cd "$(dirname "$0")/../../.."
C422="model.depth_input=true model.depth_cue=true model.backbone_stride=4 model.image_semantic=true \
model.surface_lift=true train.warmup=20 train.schedule=cosine loss.class_weights=enet loss.enet_c=1.1 \
train.steps=422 train.time_limit_min=0 model.det_seeds=heatmap model.colour_skip=true"
F422="loss.enet_c=1.02 model.occupancy_split=true"
R=out/runsF60/perception

python scripts/train_perception.py --config small --data out/pdata40p/train36 --out $R $C422 $F422 \
    train.steps=840 train.time_limit_min=58
python scripts/eval_perception.py --ckpt $R/checkpoint.pt --data out/pdata40p/hold4 --out $R/eval_hold4
python scripts/fit_threshold.py --ckpt $R/checkpoint.pt --data out/pdata40p/hold4 --thresholds 0.3,0.35,0.4,0.45,0.5 \
    --out $R/thr_hold4.json
