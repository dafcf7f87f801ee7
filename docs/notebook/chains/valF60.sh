#!/usr/bin/env bash
# out/valF60.sh, reconstructed from docs/notebook/RESULTS.md, "The split recipe at the issue's 60 minutes: five object
# classes, mAP@0.25 19.8, zeroing the images costs 13.2 mIoU points (issue 11)" (2026-12-22). The notebook: "val_unseen
# (`bash out/valF60.sh`): the readout copy at the best hold4 P, then `python scripts/eval_perception.py --ckpt
# out/runsF60/perception/checkpoint_read.pt --data out/pdata40p/val_unseen --out out/runsF60/perception/eval
# --zero-images` and `--export-features`"; the script was never committed and is lost. This is a reconstruction from
# the notebook's text, not the original.
#
# The readout copy is diag_threshold.py --save-best (today scripts/fit_threshold.py) over the hold4 sweep of
# trainF60.sh, at the middle level (0.4 m, rule 11 chose by mIoU there): P = 0.5. The export's folder is this
# reconstruction's.
set -euo pipefail
cd "$(dirname "$0")/../../.."
R=out/runsF60/perception
python scripts/fit_threshold.py --ckpt $R/checkpoint.pt --data out/pdata40p/hold4 --thresholds 0.3,0.35,0.4,0.45,0.5 \
    --save-best $R/checkpoint_read.pt
python scripts/eval_perception.py --ckpt $R/checkpoint_read.pt --data out/pdata40p/val_unseen --out $R/eval --zero-images
python scripts/eval_perception.py --ckpt $R/checkpoint_read.pt --data out/pdata40p/val_unseen --out $R/features_val_unseen \
    --export-features
