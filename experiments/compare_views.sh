#!/usr/bin/env bash
# The views arms of the comparison "does the volume beat the views?": the views agent (ver_model/views.py) trained by
# the learned-VER row's recipe (R2R, SAP, the `small` preset, 40 procedural training houses, 2285 updates by step)
# on the views of the same perception model (learned views) and on each view's rendered classes (oracle views), for
# each seed of SEEDS; scored on R2R val_unseen (6 houses, 306 instructions), and with its features zeroed. The
# learned views come from the perception checkpoint experiments/nav_learned_ver.sh trains, which this script runs
# first where it is missing (ARMS picks the arms).
# Measured (docs/results/navigation.md, "The volume against the views"): the oracle views, seeds 0 / 1 / 2,
# SR 46.08 / 46.73 / 40.52. The learned views are not yet measured.
# Time on 2 CPU cores: the learned-VER chain first (about 2.5 hours, once), the view exports 10 minutes, each arm and
# seed 11-13 minutes of training (0.3 s an update on one thread) and a minute of evaluation.
#
#   bash experiments/compare_views.sh                  # seeds 0 1 2
#   SEEDS=0 bash experiments/compare_views.sh          # one seed
#   ARMS=views_oracle bash experiments/compare_views.sh    # the oracle views alone (no perception model needed)
#   SMOKE=1 bash experiments/compare_views.sh          # the whole chain at tiny sizes, 5-8 minutes
source "$(dirname "$0")/lib.sh"
BENCH=${BENCH:-$(smoke out/smoke/bench out/bench/nav40)}
DATA=${DATA:-$(smoke out/smoke/data_all out/data/nav40_96)}
OUT=${OUT:-$(smoke out/smoke/compare_views out/experiments/compare_views)}
VER_OUT=${VER_OUT:-$(smoke out/smoke/nav_learned_ver out/experiments/nav_learned_ver)}
SEEDS=${SEEDS:-$(smoke 0 "0 1 2")}
ARMS=${ARMS:-views views_oracle}
STEPS=${STEPS:-$(smoke 10 2285)}
PERCEPTION=$VER_OUT/perception/checkpoint.pt
case " $ARMS " in
  *" views "*) [ -f "$VER_OUT/navigation/eval/ver_metrics.json" ] || BENCH=$BENCH DATA=$DATA OUT=$VER_OUT \
      bash "$(dirname "$0")/nav_learned_ver.sh" ;;
  *) bench $BENCH
     render $BENCH $DATA all ;;
esac
for split in train val_unseen; do
  for arm in $ARMS; do
    step "the $arm of $split"
    case $arm in
      views) source_flag="--ckpt $PERCEPTION" ;;
      views_oracle) source_flag="--oracle" ;;
      *) echo "ARMS: views or views_oracle, not $arm" >&2; exit 2 ;;
    esac
    [ -f $OUT/$arm/$split/export.json ] || $PY -m ver_cli.export_views --data $DATA/$split --out $OUT/$arm/$split \
        $source_flag
  done
done
for seed in $SEEDS; do
  for arm in $ARMS; do
    run=$OUT/${arm}_s$seed
    step "training $run ($STEPS updates)"
    [ -f $run/checkpoint.pt ] || $PY -m ver_cli.train_nav --data $BENCH --dataset r2r --tasks sap \
        --features $OUT/$arm/train --pretrain-steps $STEPS --steps 0 --threads 1 --seed $seed --out $run
    nav_eval $BENCH $run $OUT/$arm/val_unseen $arm
    nav_eval $BENCH $run $OUT/$arm/val_unseen ${arm}_zero_visual --zero-visual
  done
done
step "done: $OUT/*_s*/eval/*_metrics.md"
