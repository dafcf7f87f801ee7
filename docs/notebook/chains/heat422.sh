#!/usr/bin/env bash
# out/heat422.sh, reconstructed from docs/notebook/RESULTS.md, "The heatmap seeds at 422 steps; three detection
# protocols; colour alone names more pixels than the 2D head (issue 11)" (2026-12-22). The notebook: "The heatmap arm
# was resumed from its step-300 checkpoint (`out/runsH422`: optimiser and step restored, the learning rate a function
# of the step; only the data order after step 300 differs from an unbroken run ...) and trained to 422 on both cores
# (`bash out/heat422.sh`)"; the script was never committed and is lost. This is a reconstruction from the notebook's
# text, not the original.
#
# The copy keeps out/runsH at step 300, which the section evaluates again (inferred: the notebook does not say how
# out/runsH422 was made from it). train_perception.py resumes from the checkpoint it finds in --out.
set -euo pipefail
cd "$(dirname "$0")/../../.."
[ -d out/runsH422 ] || cp -r out/runsH out/runsH422
python scripts/train_perception.py --config small --data out/pdata40p/train36 --out out/runsH422/perception \
    model.depth_input=true model.depth_cue=true model.backbone_stride=4 model.image_semantic=true \
    model.surface_lift=true train.warmup=20 train.schedule=cosine loss.class_weights=enet loss.enet_c=1.1 \
    train.steps=422 train.time_limit_min=0 model.det_seeds=heatmap
