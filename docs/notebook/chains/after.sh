#!/usr/bin/env bash
# out/after.sh, reconstructed from docs/notebook/RESULTS.md, "Depth and a colour lookup, with no 3D learning, name more
# of the volume than the model; the colour skip at 422 steps; the 2D head's classes lifted into the volume (issue
# 11)" (2026-12-22), subsection "val_unseen, once (198 viewpoints)"; see chain.sh. Never committed and lost; this is a
# reconstruction from the notebook's text, not the original.
#
# The depth-sensor baselines on val_unseen: the views' depth voxelised with the rendered classes, and with each
# pixel's colour class (the colour rule fitted on every 4th viewpoint of train36, 32 bins a channel); no learning.
# The JSON outputs are this reconstruction's.
set -euo pipefail
cd "$(dirname "$0")/../../.."
mkdir -p out/baselines40p
python diagnostics/depth_baseline.py --data out/pdata40p/val_unseen --out out/baselines40p/depth_rendered_val_unseen.json
python diagnostics/depth_baseline.py --data out/pdata40p/val_unseen --colour-fit out/pdata40p/train36 --bins 32 --every 4 \
    --out out/baselines40p/depth_colour_val_unseen.json
