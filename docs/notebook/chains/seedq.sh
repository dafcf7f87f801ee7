#!/usr/bin/env bash
# out/seedq.sh, reconstructed from docs/notebook/RESULTS.md, "The box head's queries seeded from the occupancy: 3x the
# boxes localised, detection still near 0 (issue 11)" (2026-12-21), the item "48 seeds instead of 24". The notebook
# runs `bash out/seedq.sh` for out/runsSQ: "`model.det_queries=48`, else as the occupancy arm; 2 threads ... 30
# minutes for the same 422 steps"; the script was never committed and is lost. This is a reconstruction from the
# notebook's text, not the original.
#
# The 48-queries rule (docs/notebook/selection_rules.md, rule 2's section) judged it on hold4, then val_unseen once;
# those two evaluations follow the training here (inferred: the notebook does not say this chain ran them).
set -euo pipefail
cd "$(dirname "$0")/../../.."
LM="model.depth_input=true model.depth_cue=true model.backbone_stride=4 model.image_semantic=true \
model.surface_lift=true train.warmup=20 train.schedule=cosine loss.class_weights=enet loss.enet_c=1.1"
R=out/runsSQ/perception

OMP_NUM_THREADS=2 python scripts/train_perception.py --config small --data out/pdata40p/train36 --out $R \
    $LM train.steps=422 train.time_limit_min=0 model.det_seeds=occupancy model.det_queries=48
python scripts/eval_perception.py --ckpt $R/checkpoint.pt --data out/pdata40p/hold4 --out $R/eval_hold4s
python scripts/eval_perception.py --ckpt $R/checkpoint.pt --data out/pdata40p/val_unseen --out $R/eval
