#!/usr/bin/env bash
# out/evalseed.sh, reconstructed from docs/notebook/RESULTS.md, "The box head's queries seeded from the occupancy: 3x
# the boxes localised, detection still near 0 (issue 11)" (2026-12-21). The notebook says "`bash out/evalseed.sh`
# evaluated them; the plain form of each evaluation is `python scripts/eval_perception.py --ckpt RUN/checkpoint.pt
# --data out/pdata40p/hold4 --out RUN/eval_hold4s`"; the script was never committed and is lost. This is a
# reconstruction from the notebook's text, not the original.
#
# First the held-out houses (hold4, 149 viewpoints) for the learned (out/runsLM), occupancy (out/runsSO) and label
# (out/runsSG) seeds: what rule 2 judged. Then the section's other evaluations, which the notebook prints without
# saying whether this chain ran them: val_unseen once each (LM's rerun "for the new column"), the occupancy arm with
# its images zeroed and its feature export, and diag_boxes.py on 40 held-out viewpoints. Logs and the export's
# folder are this reconstruction's.
set -euo pipefail
cd "$(dirname "$0")/../../.."
for R in out/runsLM/perception out/runsSO/perception out/runsSG/perception; do
  python scripts/eval_perception.py --ckpt $R/checkpoint.pt --data out/pdata40p/hold4 --out $R/eval_hold4s
done

python scripts/eval_perception.py --ckpt out/runsLM/perception/checkpoint.pt --data out/pdata40p/val_unseen \
    --out out/runsLM/perception/eval
python scripts/eval_perception.py --ckpt out/runsSO/perception/checkpoint.pt --data out/pdata40p/val_unseen \
    --out out/runsSO/perception/eval --zero-images
python scripts/eval_perception.py --ckpt out/runsSG/perception/checkpoint.pt --data out/pdata40p/val_unseen \
    --out out/runsSG/perception/eval
python scripts/eval_perception.py --ckpt out/runsSO/perception/checkpoint.pt --data out/pdata40p/val_unseen \
    --out out/runsSO/perception/features_val_unseen --export-features
for R in out/runsLM/perception out/runsSO/perception out/runsSG/perception; do
  python diagnostics/diag_boxes.py --ckpt $R/checkpoint.pt --data out/pdata40p/hold4 --limit 40 > $R/diag_boxes_hold4.txt
done
