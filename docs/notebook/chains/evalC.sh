#!/usr/bin/env bash
# out/evalC.sh, reconstructed from docs/notebook/RESULTS.md, "The heatmap seeds at 422 steps; three detection
# protocols; colour alone names more pixels than the 2D head (issue 11)" (2026-12-22), subsection "The colour skip,
# at step 300 against the heatmap arm at step 300". The notebook evaluates C on the held-out houses with
# `bash out/evalC.sh`; the script was never committed and is lost. This is a reconstruction from the notebook's text,
# not the original.
#
# C's step-300 checkpoint (colour300.sh; its folder name is this reconstruction's) on hold4, what rule 4 judged.
# "val_unseen was not run for C (time)."
set -euo pipefail
cd "$(dirname "$0")/../../.."
R=out/runsC300colour/perception
python scripts/eval_perception.py --ckpt $R/checkpoint.pt --data out/pdata40p/hold4 --out $R/eval_hold4
