#!/usr/bin/env bash
# The navigation experiment on procedural houses (issue 5 §3). VER features exported from the small
# perception model (deconv); the nav benchmark has the perception benchmark's houses (seed 1) with 30
# paths per train house. Three agents trained side by side (one torch thread each): the full model and
# the two ablations of table_overalldesign; each gets PRE pretraining mini-batches (MLM, SAP, OG) and
# STEPS DAgger mini-batches on R2R + REVERIE train. Then closed-loop evaluation on val_unseen.
# Needs benchmarks/make_perception_data.sh and run_coarse2fine.sh first.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
PRE=${PRE:-300}
STEPS=${STEPS:-120}
BENCH=out/nbench
CKPT=out/runs/small_deconv/checkpoint.pt
[ -d $BENCH/R2R ] || $PY scripts/make_benchmark.py --out $BENCH --seed 1 --train-houses 8 --val-unseen-houses 2 --test-houses 1 --paths-per-house 30
for split in train val_unseen; do
  [ -d out/features/$split ] || $PY scripts/eval_perception.py --ckpt $CKPT --data out/pdata/$split --out out/features/$split --export-features
done
train() {  # name, extra flags
  $PY scripts/train_nav.py --data $BENCH --dataset r2r reverie --features out/features/train --out out/runs/$1 \
      --pretrain-steps $PRE --pretrain-lr 1e-3 --steps $STEPS --lr 3e-4 --batch 8 --threads 1 "${@:2}" > out/runs/$1.log 2>&1
}
mkdir -p out/runs
train nav_full & train nav_no_state --no-volume-state & train nav_no_memory --no-episodic-memory & wait
ev() {  # name, dataset, extra flags
  $PY scripts/evaluate.py --data $BENCH --dataset $2 --split val_unseen --ckpt out/runs/$1/checkpoint.pt \
      --features out/features/val_unseen --out out/runs/$1/eval_$2 "${@:3}"
}
for d in r2r reverie r4r; do
  ev nav_full $d --agent ver random shortest
  ev nav_full $d --agent ver --zero-visual
done
ev nav_no_state r2r --agent ver --name ver_no_volume_state
ev nav_no_memory r2r --agent ver --name ver_no_episodic_memory
