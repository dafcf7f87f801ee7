#!/usr/bin/env bash
# Navigation, the oracle-VER agent: the ground-truth occupancy of every viewpoint as one-hot classes (4 x 15 x 15
# cells), no volume state, trained on R2R (SAP, the `small` preset) over 1080 procedural training houses, seed 0;
# scored on R2R val_unseen (6 houses, 306 instructions), with the same agent's features zeroed beside it.
#
# Expected (docs/results/navigation.md): SR 73.86 / SPL 70.73 / nDTW 78.81, SR 55.23 with the features zeroed; the
# recipe's three seeds span SR 70.92-76.14. The row was made by the clock (60 minutes on one thread, 20,309 updates);
# this script runs those 20,309 updates by step, so that the result does not depend on the machine's speed.
# Time on 2 CPU cores: the benchmark 20-40 minutes, the oracle VER 10-15 minutes, training 60-70 minutes on one
# thread, evaluation 2 minutes. Disk: about 6 GB.
#
#   bash experiments/nav_oracle_ver.sh                 # SEED=1 (or 2), OUT=..., BENCH=... change them
#   SMOKE=1 bash experiments/nav_oracle_ver.sh         # the whole chain at tiny sizes, 2-3 minutes
source "$(dirname "$0")/lib.sh"
SEED=${SEED:-0}
BENCH=${BENCH:-$(smoke out/smoke/bench out/bench/nav1080)}
OUT=${OUT:-$(smoke out/smoke/nav_oracle_ver out/experiments/nav_oracle_ver_s$SEED)}
STEPS=${STEPS:-$(smoke 20 20309)}
bench $BENCH 1040
prefill_oracle $BENCH
step "training $OUT ($STEPS updates)"
[ -f $OUT/checkpoint.pt ] || $PY -m ver_cli.train_nav --data $BENCH --dataset r2r --tasks sap --features oracle \
    --no-volume-state --pretrain-steps $STEPS --steps 0 --threads 1 --seed $SEED --out $OUT
nav_eval $BENCH $OUT oracle ver_oracle
nav_eval $BENCH $OUT oracle ver_oracle_zero_visual --zero-visual
step "done: $OUT/eval/metrics.md"
