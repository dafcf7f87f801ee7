#!/usr/bin/env bash
# The comparison "does the volume beat the views?": agents of the learned-VER row's recipe (R2R, SAP, the `small`
# preset, 40 procedural training houses, 2285 updates by step, no volume state: the views agent has none), for each
# seed of SEEDS, scored on R2R val_unseen (6 houses, 306 instructions) and with their features zeroed. The arms
# (ARMS): `views`, the views agent (ver_model/views.py) on the 36 views of the learned-VER row's perception model;
# `ver`, the VER agent on the VER of the same model; `views_oracle`, the views agent on each view's rendered classes;
# `oracle_ver`, the VER agent on the oracle VER (nav_oracle_ver.sh's flags: the page's R2R rows of it were made by
# that script at these updates); `blind`, the vision-free control (nav_vision_free.sh's zeroed VER, without the
# volume state as the other arms). The perception model and its VER come from experiments/nav_learned_ver.sh
# (FEATURES_ONLY=1), run first where missing.
# DATASET=reverie trains each arm's REVERIE agent instead (one agent a dataset, as the paper: `--dataset reverie`,
# SAP and OG, the same updates), scored on REVERIE val_unseen (279 instructions: SR and RGS).
# `python diagnostics/compare_views.py [--dataset reverie]` prints the table and the sign tests from OUT.
# Measured (docs/results/navigation.md, "The volume against the views"): SR, seeds 0 / 1 / 2, the oracle views
# 46.08 / 46.73 / 40.52; the learned VER 52.61 / 51.63 / 58.50; the learned views 48.04 / 46.08 / 48.04. REVERIE
# SR and RGS are on the same page.
# Time on 2 CPU cores: the perception model and its VER about 60 minutes (once), the view exports 10 minutes, each arm
# and seed 11-13 minutes of training (0.3 s an update on one thread; REVERIE's 9-12) and a minute of evaluation.
#
#   bash experiments/compare_views.sh                  # seeds 0 1 2, the arms views, ver and views_oracle
#   SEEDS=0 bash experiments/compare_views.sh          # one seed
#   ARMS=views_oracle bash experiments/compare_views.sh    # the oracle views alone (no perception model needed)
#   DATASET=reverie ARMS="ver views views_oracle oracle_ver blind" SEEDS=0 bash experiments/compare_views.sh
#   SMOKE=1 bash experiments/compare_views.sh          # the whole chain at tiny sizes, 5-8 minutes
source "$(dirname "$0")/lib.sh"
BENCH=${BENCH:-$(smoke out/smoke/bench out/bench/nav40)}
DATA=${DATA:-$(smoke out/smoke/data_all out/data/nav40_96)}
OUT=${OUT:-$(smoke out/smoke/compare_views out/experiments/compare_views)}
VER_OUT=${VER_OUT:-$(smoke out/smoke/nav_learned_ver out/experiments/nav_learned_ver)}
SEEDS=${SEEDS:-$(smoke 0 "0 1 2")}
ARMS=${ARMS:-views ver views_oracle}
STEPS=${STEPS:-$(smoke 10 2285)}
DATASET=${DATASET:-r2r}
case $DATASET in
  r2r) tasks="sap"; tag="" ;;
  reverie) tasks="sap og"; tag="_reverie" ;;
  *) echo "DATASET: r2r or reverie, not $DATASET" >&2; exit 2 ;;
esac
export NAV_DATASET=$DATASET       # nav_eval's dataset
PERCEPTION=$VER_OUT/perception/checkpoint.pt
case " $ARMS " in
  *" views "*|*" ver "*) [ -f "$VER_OUT/features/val_unseen/export.json" ] || BENCH=$BENCH DATA=$DATA OUT=$VER_OUT \
      FEATURES_ONLY=1 bash "$(dirname "$0")/nav_learned_ver.sh" ;;
  *" views_oracle "*) bench $BENCH
     render $BENCH $DATA all ;;
esac
case " $ARMS " in
  *" oracle_ver "*|*" blind "*) bench $BENCH
     prefill_oracle $BENCH ;;
esac
features() {  # ARM SPLIT: the feature cache an arm reads
  case $1 in
    ver) echo $VER_OUT/features/$2 ;;
    oracle_ver|blind) echo oracle ;;
    *) echo $OUT/$1/$2 ;;
  esac
}
for split in train val_unseen; do
  for arm in $ARMS; do
    case $arm in
      views) source_flag="--ckpt $PERCEPTION" ;;
      views_oracle) source_flag="--oracle" ;;
      ver|oracle_ver|blind) continue ;;
      *) echo "ARMS: views, ver, views_oracle, oracle_ver or blind, not $arm" >&2; exit 2 ;;
    esac
    step "the $arm of $split"
    [ -f $OUT/$arm/$split/export.json ] || $PY -m ver_cli.export_views --data $DATA/$split --out $OUT/$arm/$split \
        $source_flag
  done
done
for seed in $SEEDS; do
  for arm in $ARMS; do
    run=$OUT/${arm}${tag}_s$seed
    state=""                      # the VER agent without its volume state (views agents have no such option)
    case $arm in
      ver|oracle_ver) state="--no-volume-state" ;;
      blind) state="--zero-visual --no-volume-state" ;;   # the VER arms' agent with zeros for its VER
    esac
    step "training $run ($STEPS updates)"
    [ -f $run/checkpoint.pt ] || $PY -m ver_cli.train_nav --data $BENCH --dataset $DATASET --tasks $tasks \
        --features $(features $arm train) $state --pretrain-steps $STEPS --steps 0 --threads 1 --seed $seed --out $run
    if [ $arm = blind ]; then     # trained and scored with zeros in place of the VER
      nav_eval $BENCH $run oracle ver_blind --zero-visual
      continue
    fi
    nav_eval $BENCH $run $(features $arm val_unseen) $arm
    nav_eval $BENCH $run $(features $arm val_unseen) ${arm}_zero_visual --zero-visual
  done
done
step "done: $OUT/*_s*/eval/*_metrics.md"
