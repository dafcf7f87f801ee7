#!/usr/bin/env bash
# out/eval422.sh, reconstructed from docs/notebook/RESULTS.md, "The heatmap seeds at 422 steps; three detection
# protocols; colour alone names more pixels than the 2D head (issue 11)" (2026-12-22), subsection "The heatmap arm at
# the recipe's 422 steps: the rule fails on the volume". The notebook evaluates out/runsH422 on the held-out houses
# with `bash out/eval422.sh` and prints the diag_boxes.py and val_unseen commands; the script was never committed
# and is lost. This is a reconstruction from the notebook's text, not the original.
#
# Held-out houses (what rule 3 judged; eval_perception.py scores the three detection protocols in one pass), the
# boxes on 40 of them, and val_unseen once (no --zero-images or export, "for time"). Inferred: the hold4 folder's
# name, the log file, and whether the val_unseen evaluation and the step-300 model's re-evaluation (the section's
# "evaluated again with this code", run beside colour300.sh) were part of this chain.
set -euo pipefail
cd "$(dirname "$0")/../../.."
R=out/runsH422/perception
python scripts/eval_perception.py --ckpt $R/checkpoint.pt --data out/pdata40p/hold4 --out $R/eval_hold4
python diagnostics/diag_boxes.py --ckpt $R/checkpoint.pt --data out/pdata40p/hold4 --limit 40 > $R/diag_boxes_hold4.txt
OMP_NUM_THREADS=2 python scripts/eval_perception.py --ckpt $R/checkpoint.pt --data out/pdata40p/val_unseen --out $R/eval
python scripts/eval_perception.py --ckpt out/runsH/perception/checkpoint.pt --data out/pdata40p/hold4 \
    --out out/runsH/perception/eval_hold4_protocols
