#!/usr/bin/env bash
# out/chain.sh, reconstructed from docs/notebook/RESULTS.md, "Depth and a colour lookup, with no 3D learning, name more
# of the volume than the model; the colour skip at 422 steps; the 2D head's classes lifted into the volume (issue
# 11)" (2026-12-22), subsection "val_unseen, once (198 viewpoints)". The notebook prints the evaluations of C422 and
# S422 and the depth baselines on val_unseen and names two scripts for them, "(`bash out/chain.sh`, `out/after.sh`)";
# both were never committed and are lost. This is a reconstruction from the notebook's text, not the original.
#
# Which command was in which script is not said: here chain.sh evaluates the two models (with the images zeroed)
# and after.sh runs the baselines.
set -euo pipefail
cd "$(dirname "$0")/../../.."
for R in out/runsC422/perception out/runsS422/perception; do
  python scripts/eval_perception.py --ckpt $R/checkpoint.pt --data out/pdata40p/val_unseen --out $R/eval --zero-images
done
