#!/usr/bin/env bash
# The perception benchmark data: 8 train and 2 val_unseen procedural houses (seed 1), every viewpoint
# rendered with the 36-view rig at 96x96 and all labels.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
$PY scripts/make_benchmark.py --out out/pbench --seed 1 --train-houses 8 --val-unseen-houses 2 --test-houses 1 --paths-per-house 6
for split in train val_unseen; do
  $PY scripts/render_dataset.py --data out/pbench --split $split --out out/pdata/$split --width 96 --height 96 --workers 2
done
