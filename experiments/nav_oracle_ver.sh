#!/usr/bin/env bash
# Navigation, the oracle-VER agent: the ground-truth occupancy of every viewpoint as one-hot classes (4 x 15 x 15
# cells), no volume state, trained on R2R (SAP, the `small` preset) over 1080 procedural training houses, seed 0;
# scored on R2R val_unseen (6 houses, 306 instructions), with the same agent's features zeroed beside it.
#
# Expected (docs/results/navigation.md): SR 73.9 / SPL 70.7 / nDTW 78.8, SR 55.2 with the features zeroed; the three
# seeds of the recipe span SR 70.9-76.1. The row was made by the clock (60 minutes on one thread, 20,309 updates);
# this script runs those 20,309 updates by step, so it does not depend on the machine's speed.
# Time on 2 CPU cores: the benchmark 25-40 minutes, the oracle VER 10-15 minutes, training 60-70 minutes on one
# thread, evaluation 2 minutes. Disk: about 6 GB.
#
#   bash experiments/nav_oracle_ver.sh                 # SEED=1, OUT=..., BENCH=... to change them
#   SMOKE=1 bash experiments/nav_oracle_ver.sh         # the whole chain at tiny sizes, 2-3 minutes
source "$(dirname "$0")/lib.sh"
SEED=${SEED:-0}
if [ "$SMOKE" = 1 ]; then
  BENCH=${BENCH:-out/smoke/bench}; OUT=${OUT:-out/smoke/nav_oracle_ver}
  HOUSES="--train-houses 3 --val-unseen-houses 1 --test-houses 1 --paths-per-house 4"; STEPS=${STEPS:-20}
else
  BENCH=${BENCH:-out/bench/nav1080}; OUT=${OUT:-out/experiments/nav_oracle_ver_s$SEED}
  HOUSES="--train-houses 40 --val-unseen-houses 6 --test-houses 2 --paths-per-house 34 --extra-train-houses 1040"
  STEPS=${STEPS:-20309}
fi
step "benchmark $BENCH"
[ -f $BENCH/splits.json ] || $PY -m ver_cli.make_benchmark --out $BENCH --seed 7 $HOUSES --workers 2
step "oracle VER of every viewpoint"
prefill_oracle $BENCH
step "training $OUT ($STEPS updates)"
[ -f $OUT/checkpoint.pt ] || $PY -m ver_cli.train_nav --data $BENCH --dataset r2r --tasks sap --features oracle \
    --no-volume-state --pretrain-steps $STEPS --steps 0 --threads 1 --seed $SEED --out $OUT
step "evaluation on val_unseen"
for zero in "" --zero-visual; do
  name=ver_oracle${zero:+_zero_visual}
  [ -f $OUT/eval/${name}_metrics.json ] || $PY -m ver_cli.evaluate --data $BENCH --dataset r2r --split val_unseen \
      --agent ver --ckpt $OUT/checkpoint.pt --features oracle --out $OUT/eval --name $name $zero
done
step "done: $OUT/eval/metrics.md"
