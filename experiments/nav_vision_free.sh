#!/usr/bin/env bash
# Navigation, the vision-free control: the full agent (volume state and episodic memory) trained and scored with its
# VER replaced by zeros, so that it reads only the instruction and the graph (with the memory nodes' position
# features); R2R (SAP, the `small` preset), 40 procedural training houses, 2285 updates by step, seed 0; scored on
# R2R val_unseen (6 houses, 306 instructions).
#
# Expected (docs/results/navigation.md): SR 42.48 / SPL 39.92 / nDTW 58.36.
# Time on 2 CPU cores: the benchmark 3-7 minutes, the oracle VER (read, then zeroed) 2 minutes, training 60-100
# minutes (1.6-2.6 s an update), evaluation 2 minutes.
#
#   bash experiments/nav_vision_free.sh
#   SMOKE=1 bash experiments/nav_vision_free.sh        # the whole chain at tiny sizes, 2-3 minutes
source "$(dirname "$0")/lib.sh"
BENCH=${BENCH:-$(smoke out/smoke/bench out/bench/nav40)}
OUT=${OUT:-$(smoke out/smoke/nav_vision_free out/experiments/nav_vision_free)}
STEPS=${STEPS:-$(smoke 10 2285)}
bench $BENCH
prefill_oracle $BENCH
step "training $OUT ($STEPS updates)"
[ -f $OUT/checkpoint.pt ] || $PY -m ver_cli.train_nav --data $BENCH --dataset r2r --tasks sap --features oracle \
    --zero-visual --pretrain-steps $STEPS --steps 0 --threads 1 --seed 0 --out $OUT
nav_eval $BENCH $OUT oracle ver_blind --zero-visual
step "done: $OUT/eval/metrics.md"
