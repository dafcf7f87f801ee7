#!/usr/bin/env bash
# The general navigation driver (docs/notebook/RESULTS.md; the rows of docs/results/navigation.md name its uses). One heavy job at a time on this 2-core machine.
#   1. the benchmark: TRAIN_HOUSES (16; RESULTS uses 40: BENCH=out/nav40 TRAIN_HOUSES=40) train, 6 val_unseen,
#      2 test procedural houses (seed 7), 34 R2R paths per train house
#      (val_unseen: 17 per house = 306 instructions);
#   2. the oracle VER (ground-truth occupancy, one-hot) of every viewpoint;
#   3. the learned VER: FEATURES (default out/features10, exported by experiments/run_perception.sh);
#   4. agents, each trained for at most MINUTES on DATASETS (default r2r + reverie) train with TASKS (default SAP
#      and OG; DATASETS=r2r TASKS=sap: an R2R agent, the paper's protocol), the small preset:
#      oracle VER; learned VER; learned VER without volume state; learned VER without episodic memory
#      (WHAT picks among oracle full no_state no_memory oracle_no_state oracle_no_memory, and oracle_share: the
#      oracle VER as the class shares of every cell instead of one-hot majority classes; blind: trained and scored
#      with the VER replaced by zeros, the vision-free control); and on R4R train
#      (SAP, R4R_STEPS mini-batches: an R4R update costs about 3x an R2R one) oracle_r4r, full_r4r, and
#      oracle_r4r_ft: the oracle R2R agent INIT (default $RUNS/nav_oracle/checkpoint.pt) fine-tuned on R4R;
#   5. closed-loop evaluation on val_unseen: EVAL (default R2R, REVERIE, R4R), with random, shortest-path and the
#      features-zeroed rows (the oracle's on R2R).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
MINUTES=${MINUTES:-60}
STEPS=${STEPS:-1700}            # the cosine schedule's length; the time limit usually ends training first
BENCH=${BENCH:-out/nav10}
FEATURES=${FEATURES:-out/features10}
RUNS=${RUNS:-out/runs10}
[ -f $BENCH/splits.json ] || $PY scripts/make_benchmark.py --out $BENCH --seed 7 --train-houses ${TRAIN_HOUSES:-16} --val-unseen-houses 6 \
    --test-houses 2 --paths-per-house 34
mkdir -p $RUNS
train() {  # name, features, extra flags
  [ -f $RUNS/$1/checkpoint.pt ] || $PY scripts/train_nav.py --data $BENCH --dataset ${DATASETS:-r2r reverie} \
      --tasks ${TASKS:-sap og} --features $2 --out $RUNS/$1 --pretrain-steps $STEPS --time-limit $MINUTES --steps 0 \
      "${@:3}" > $RUNS/$1.log 2>&1
}
train_r4r() {  # name, features, extra flags: an R4R agent (the paper pretrains R4R's own agent on R4R)
  [ -f $RUNS/$1/checkpoint.pt ] || $PY scripts/train_nav.py --data $BENCH --dataset r4r --features $2 \
      --out $RUNS/$1 --pretrain-steps ${R4R_STEPS:-450} --time-limit $MINUTES --steps 0 "${@:3}" > $RUNS/$1.log 2>&1
}
ev() {  # name, features, dataset, the result's name, extra flags; skipped when its metrics exist
  [ -f $RUNS/$1/eval_$3/$4_metrics.json ] || $PY scripts/evaluate.py --data $BENCH --dataset $3 --split val_unseen \
      --ckpt $RUNS/$1/checkpoint.pt --features $2 --out $RUNS/$1/eval_$3 --agent ver --name $4 "${@:5}"
}
for what in ${WHAT:-oracle full no_state no_memory}; do
  case $what in
    oracle) train nav_oracle oracle ;;
    oracle_share) train nav_oracle_share oracle_share ;;
    blind) train nav_blind oracle --zero-visual ;;
    full) train nav_full $FEATURES/train ;;
    no_state) train nav_no_state $FEATURES/train --no-volume-state ;;
    no_memory) train nav_no_memory $FEATURES/train --no-episodic-memory ;;
    oracle_no_state) train nav_oracle_no_state oracle --no-volume-state ;;
    oracle_no_memory) train nav_oracle_no_memory oracle --no-episodic-memory ;;
    oracle_r4r) train_r4r nav_oracle_r4r oracle ;;
    full_r4r) train_r4r nav_full_r4r $FEATURES/train ;;
    oracle_r4r_ft) train_r4r nav_oracle_r4r_ft oracle --tasks sap --init ${INIT:-$RUNS/nav_oracle/checkpoint.pt} ;;
  esac
done
for d in ${EVAL:-r2r reverie r4r}; do
  [ -f $RUNS/baselines_$d/random_metrics.json ] || $PY scripts/evaluate.py --data $BENCH --dataset $d \
      --split val_unseen --agent random shortest --out $RUNS/baselines_$d
  [ -f $RUNS/nav_oracle/checkpoint.pt ] && ev nav_oracle oracle $d ver_oracle
  [ -f $RUNS/nav_oracle/checkpoint.pt ] && [ $d = r2r ] && ev nav_oracle oracle $d ver_oracle_zero_visual --zero-visual
  [ -f $RUNS/nav_oracle_share/checkpoint.pt ] && ev nav_oracle_share oracle_share $d ver_oracle_share
  [ -f $RUNS/nav_oracle_share/checkpoint.pt ] && [ $d = r2r ] && ev nav_oracle_share oracle_share $d \
      ver_oracle_share_zero_visual --zero-visual
  [ -f $RUNS/nav_blind/checkpoint.pt ] && [ $d = r2r ] && ev nav_blind oracle $d ver_blind --zero-visual
  if [ -f $RUNS/nav_full/checkpoint.pt ]; then
    ev nav_full $FEATURES/val_unseen $d ver
    ev nav_full $FEATURES/val_unseen $d ver_zero_visual --zero-visual
  fi
done
[ -f $RUNS/nav_oracle_r4r/checkpoint.pt ] && ev nav_oracle_r4r oracle r4r ver_oracle_r4r
[ -f $RUNS/nav_full_r4r/checkpoint.pt ] && ev nav_full_r4r $FEATURES/val_unseen r4r ver_r4r
[ -f $RUNS/nav_oracle_r4r_ft/checkpoint.pt ] && ev nav_oracle_r4r_ft oracle r4r ver_oracle_r4r_ft
[ -f $RUNS/nav_no_state/checkpoint.pt ] && ev nav_no_state $FEATURES/val_unseen r2r ver_no_volume_state
[ -f $RUNS/nav_no_memory/checkpoint.pt ] && ev nav_no_memory $FEATURES/val_unseen r2r ver_no_episodic_memory
[ -f $RUNS/nav_oracle_no_state/checkpoint.pt ] && ev nav_oracle_no_state oracle r2r ver_oracle_no_volume_state
[ -f $RUNS/nav_oracle_no_memory/checkpoint.pt ] && ev nav_oracle_no_memory oracle r2r ver_oracle_no_episodic_memory
echo "tables: $RUNS/*/eval_*/metrics.md, $RUNS/baselines_*/metrics.md"
