#!/usr/bin/env bash
# out/heat.sh, reconstructed from docs/notebook/RESULTS.md, "A centre heatmap for the box head's queries (issue 11)"
# (2026-12-22). The notebook says "the heatmap arm alone was trained on both cores (`bash out/heat.sh`, 8.8-17 s a
# step as the machine's load varied)" and gives the recipe; the script was never committed and is lost. This is a
# reconstruction from the notebook's text, not the original.
#
# The LM recipe with model.det_seeds=heatmap, 36 training houses, seed 0, 422 steps by step (train.time_limit_min=0).
# In the notebook the run did not reach step 422: it was stopped by hand at its step-300 checkpoint (the cosine at
# 1.5e-4 of 5e-4) so that the session could evaluate it (evalheat.sh), and resumed to 422 in the next session
# (heat422.sh). Rule 3 (docs/notebook/selection_rules.md) was written for it.
set -euo pipefail
cd "$(dirname "$0")/../../.."
python scripts/train_perception.py --config small --data out/pdata40p/train36 --out out/runsH/perception \
    model.depth_input=true model.depth_cue=true model.backbone_stride=4 model.image_semantic=true \
    model.surface_lift=true train.warmup=20 train.schedule=cosine loss.class_weights=enet loss.enet_c=1.1 \
    train.steps=422 train.time_limit_min=0 model.det_seeds=heatmap
