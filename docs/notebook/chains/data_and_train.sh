#!/usr/bin/env bash
# out/data_and_train.sh, reconstructed from docs/notebook/RESULTS.md, "Depth and a colour lookup, with no 3D learning,
# name more of the volume than the model; the colour skip at 422 steps; the 2D head's classes lifted into the volume
# (issue 11)" (2026-12-22). The notebook: "`out/` was gone, so `out/nav40p` and `out/pdata40p` were made again from
# their seeds (`make_benchmark.py --out out/nav40p --seed 7 --train-houses 40 --val-unseen-houses 6 --test-houses 2
# --paths-per-house 34`, then `render_dataset.py ... --width 96 --height 96 --workers 2` for train and val_unseen: 64 s
# and 11 minutes; `bash out/data_and_train.sh`)", and C422 trained in that session; the script was never committed
# and is lost. This is a reconstruction from the notebook's text, not the original.
#
# 1. the 40-house benchmark and its renders (the same renders as before: diag_colour.py gives the earlier held-out
#    figures to the last digit);
# 2. train36 / hold4 / seen4, "folders of links to the <scan>.h5 files of out/pdata40p/train": the first 36 and the
#    last 4 training houses in splits.json's order, and the first four of train36 by name (inferred: how the links
#    were made);
# 3. C422, the heatmap recipe + the colour skip, 422 steps by step (rule 5);
# 4. S422, C422 + the semantic lift, "trained right after C422 on the same machine" (rule 7; inferred: the notebook
#    does not say this chain trained it).
set -euo pipefail
cd "$(dirname "$0")/../../.."
python scripts/make_benchmark.py --out out/nav40p --seed 7 --train-houses 40 --val-unseen-houses 6 --test-houses 2 \
    --paths-per-house 34
python scripts/render_dataset.py --data out/nav40p --split train --out out/pdata40p/train --width 96 --height 96 --workers 2
python scripts/render_dataset.py --data out/nav40p --split val_unseen --out out/pdata40p/val_unseen --width 96 --height 96 \
    --workers 2

read -r -a TRAIN < <(python -c "import json; print(' '.join(json.load(open('out/nav40p/splits.json'))['train']))")
mkdir -p out/pdata40p/train36 out/pdata40p/hold4 out/pdata40p/seen4
for s in "${TRAIN[@]:0:36}"; do ln -sf ../train/$s.h5 out/pdata40p/train36/$s.h5; done
for s in "${TRAIN[@]:36:4}"; do ln -sf ../train/$s.h5 out/pdata40p/hold4/$s.h5; done
for s in $(printf '%s\n' "${TRAIN[@]:0:36}" | sort | head -4); do ln -sf ../train/$s.h5 out/pdata40p/seen4/$s.h5; done

C422="model.depth_input=true model.depth_cue=true model.backbone_stride=4 model.image_semantic=true \
model.surface_lift=true train.warmup=20 train.schedule=cosine loss.class_weights=enet loss.enet_c=1.1 \
train.steps=422 train.time_limit_min=0 model.det_seeds=heatmap model.colour_skip=true"
python scripts/train_perception.py --config small --data out/pdata40p/train36 --out out/runsC422/perception $C422
python scripts/train_perception.py --config small --data out/pdata40p/train36 --out out/runsS422/perception $C422 \
    model.semantic_lift=true
