#!/usr/bin/env bash
# out/evalheat.sh, reconstructed from docs/notebook/RESULTS.md, "A centre heatmap for the box head's queries (issue 11)"
# (2026-12-22). The notebook runs `bash out/evalheat.sh` ("the plain commands of the section above": the hold4
# evaluation and diag_boxes.py of the occupancy-seeds section) and prints the val_unseen one; the script was never
# committed and is lost. This is a reconstruction from the notebook's text, not the original.
#
# The heatmap arm at its step-300 checkpoint (out/runsH, heat.sh): held-out houses (hold4), the boxes on 40 of
# them, then val_unseen once. The diagnostic's log file is this reconstruction's.
set -euo pipefail
cd "$(dirname "$0")/../../.."
R=out/runsH/perception
python scripts/eval_perception.py --ckpt $R/checkpoint.pt --data out/pdata40p/hold4 --out $R/eval_hold4s
python diagnostics/diag_boxes.py --ckpt $R/checkpoint.pt --data out/pdata40p/hold4 --limit 40 > $R/diag_boxes_hold4.txt
python scripts/eval_perception.py --ckpt $R/checkpoint.pt --data out/pdata40p/val_unseen --out $R/eval
