#!/usr/bin/env bash
# out/valF.sh, reconstructed from docs/notebook/RESULTS.md, "Occupancy and class in two terms: the split loss names
# windows, sofas and plants in the volume at equal IoU (issue 11)" (2026-12-22), subsection "val_unseen, once (198
# viewpoints)". The notebook prints the command and names the chain; the script was never committed and is lost.
# This is a reconstruction from the notebook's text, not the original.
#
# F422, taken under rule 9 at p_occ > 0.45 (chosen on hold4), once on val_unseen with and without its images. The
# section also reports the export's viewpoint variance (44.1%, `eval_perception.py --export-features`, level 0): that
# command follows here, inferred as part of the chain, to a folder of this reconstruction's.
set -euo pipefail
cd "$(dirname "$0")/../../.."
R=out/runsF422/perception
python scripts/eval_perception.py --ckpt $R/checkpoint.pt --data out/pdata40p/val_unseen --out $R/eval \
    --zero-images --occupied-above 0.45
python scripts/eval_perception.py --ckpt $R/checkpoint.pt --data out/pdata40p/val_unseen --out $R/features_val_unseen \
    --export-features
