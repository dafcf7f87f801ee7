#!/usr/bin/env bash
# Navigation, the two reference agents on R2R val_unseen (6 houses, 306 instructions): the random walk and the
# shortest-path oracle (the teacher, SR 100 by construction).
#
# Expected (docs/results/navigation.md): random SR 9.80 / SPL 7.56; shortest path TL 9.12, SR 100.
# Time: the benchmark 3-7 minutes on 2 CPU cores, the agents seconds.
#
#   bash experiments/nav_baselines.sh
#   SMOKE=1 bash experiments/nav_baselines.sh
source "$(dirname "$0")/lib.sh"
BENCH=${BENCH:-$(smoke out/smoke/bench out/bench/nav40)}
OUT=${OUT:-$(smoke out/smoke/nav_baselines out/experiments/nav_baselines)}
bench $BENCH
step "random and shortest path"
[ -f $OUT/random_metrics.json ] || $PY -m ver_cli.evaluate --data $BENCH --dataset r2r --split val_unseen \
    --agent random shortest --out $OUT
step "done: $OUT/metrics.md"
