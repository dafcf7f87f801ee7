#!/usr/bin/env bash
# out/seed.sh, reconstructed from docs/notebook/RESULTS.md, "The box head's queries seeded from the occupancy: 3x the
# boxes localised, detection still near 0 (issue 11)" (2026-12-21). The notebook says "`bash out/seed.sh` trained the
# arms" and gives their recipe; the script was never committed and is lost. This is a reconstruction from the
# notebook's text, not the original.
#
# Two arms of the LM recipe (out/runsLM of "Head + lift with a milder ENet weighting") on the 36 training houses,
# seed 0, 422 steps by step (the same warm-up, cosine and data order as LM), side by side with one thread each:
# the box head's reference points from the occupancy (out/runsSO) and from the labels (out/runsSG, an upper bound,
# never a candidate). Rule 2 (docs/notebook/selection_rules.md) judged them. Needs out/pdata40p/train36.
# Not in the notebook (inferred): the log files.
set -euo pipefail
cd "$(dirname "$0")/../../.."
LM="model.depth_input=true model.depth_cue=true model.backbone_stride=4 model.image_semantic=true \
model.surface_lift=true train.warmup=20 train.schedule=cosine loss.class_weights=enet loss.enet_c=1.1"

mkdir -p out/runsSO out/runsSG
OMP_NUM_THREADS=1 python scripts/train_perception.py --config small --data out/pdata40p/train36 \
    --out out/runsSO/perception $LM train.steps=422 train.time_limit_min=0 model.det_seeds=occupancy \
    > out/runsSO/train.log 2>&1 &
SO=$!
OMP_NUM_THREADS=1 python scripts/train_perception.py --config small --data out/pdata40p/train36 \
    --out out/runsSG/perception $LM train.steps=422 train.time_limit_min=0 model.det_seeds=oracle \
    > out/runsSG/train.log 2>&1 &
SG=$!
wait $SO
wait $SG
