#!/usr/bin/env bash
# One arm of the navigation recipe sweep (docs/notebook/RESULTS.md): pretraining only, oracle VER,
# trained on the first N-4 training houses of BENCH, scored in closed loop on R2R of the 4 held-out training
# houses (never val_unseen), then teacher-forced replays of 400 held-out episodes (diagnostics/diag_nav.py).
#   BENCH=out/nav10 bash experiments/sweep_nav.sh A_sap --tasks sap --pretrain-steps 150
# The benchmark: scripts/make_benchmark.py --out out/nav10 --seed 7 --train-houses 16 --val-unseen-houses 6
#   --test-houses 2 --paths-per-house 34 (out/nav40: --train-houses 40). One line per arm in SWEEP/summary.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
BENCH=${BENCH:-out/nav10}
FEATURES=${FEATURES:-oracle}          # or oracle_share, oracle+rooms
SWEEP=${SWEEP:-out/sweep}
name=$1; shift
read -r T H < <($PY -c "import json,sys; s=json.load(open('$BENCH/splits.json'))['train']; print(','.join(s[:-4]), ','.join(s[-4:]))")
mkdir -p $SWEEP
[ -f $SWEEP/$name/checkpoint.pt ] || $PY scripts/train_nav.py --data $BENCH --features $FEATURES --scans $T \
    --out $SWEEP/$name --dataset r2r --steps 0 "$@" > $SWEEP/$name.log 2>&1
$PY scripts/evaluate.py --data $BENCH --dataset r2r --split train --scans $H --agent ver \
    --ckpt $SWEEP/$name/checkpoint.pt --features $FEATURES --out $SWEEP/$name/eval >> $SWEEP/$name.log 2>&1
$PY diagnostics/diag_nav.py --ckpt $SWEEP/$name/checkpoint.pt --data $BENCH --features $FEATURES --scans $H \
    --episodes 400 > $SWEEP/$name/diag.txt 2>/dev/null
echo "$name $* :: $(tail -1 $SWEEP/$name/eval/metrics.md) :: $(cat $SWEEP/$name/diag.txt)" >> $SWEEP/summary.txt
