#!/usr/bin/env bash
# out/colour300.sh, reconstructed from docs/notebook/RESULTS.md, "The heatmap seeds at 422 steps; three detection
# protocols; colour alone names more pixels than the 2D head (issue 11)" (2026-12-22), subsection "The colour skip,
# at step 300 against the heatmap arm at step 300". The notebook: "C = the heatmap recipe + `model.colour_skip=true`
# (`bash out/colour300.sh`, on both cores ...; the step count fixes the run; stopped at its step-300 checkpoint of
# the 422-step cosine)"; the script was never committed and is lost. This is a reconstruction from the notebook's
# text, not the original.
#
# Rule 4 (docs/notebook/selection_rules.md) judged it. The notebook does not name C's folder: out/runsC300colour is
# this reconstruction's (not out/runsC300, which is rule 17's). How the run was stopped is not said either; here the
# script waits for the log to pass step 300 (the step-300 checkpoint is then written; the next is at 400) and stops
# the training it started.
set -euo pipefail
cd "$(dirname "$0")/../../.."
R=out/runsC300colour/perception
mkdir -p "$(dirname $R)"
python scripts/train_perception.py --config small --data out/pdata40p/train36 --out $R \
    model.depth_input=true model.depth_cue=true model.backbone_stride=4 model.image_semantic=true \
    model.surface_lift=true train.warmup=20 train.schedule=cosine loss.class_weights=enet loss.enet_c=1.1 \
    train.steps=422 train.time_limit_min=0 model.det_seeds=heatmap model.colour_skip=true > $R.log 2>&1 &
PID=$!
past300() {
  [ -f $R/log.jsonl ] && python -c "import json, sys
sys.exit(0 if any(json.loads(l)['step'] > 300 for l in open('$R/log.jsonl') if l.strip()) else 1)"
}
until past300; do
  kill -0 $PID 2>/dev/null || break      # ended (or failed) before step 300
  sleep 30
done
kill $PID 2>/dev/null || true
wait $PID || true
