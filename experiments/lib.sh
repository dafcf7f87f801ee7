# Shared by the row scripts of experiments/ (sourced, not run). Every step is skipped when its output exists, so a
# script can be run again after a stop. SMOKE=1 runs the same chain at tiny sizes (a few minutes) into out/smoke/.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY=${PY:-.venv/bin/python}
[ -x "$PY" ] || PY=python
SMOKE=${SMOKE:-0}
step() {  # a dated line per step
  echo "[$(date -u +%H:%M:%S)] $*"
}
smoke() {  # the first argument in smoke mode, the second otherwise
  if [ "$SMOKE" = 1 ]; then echo "$1"; else echo "$2"; fi
}
bench() {  # FOLDER [EXTRA_TRAIN_HOUSES]: the navigation benchmark (seed 7: 40 training houses with 34 R2R paths each,
           # 6 val_unseen and 2 test houses; extra training houses after the test houses leave val_unseen unchanged)
  local houses
  houses=$(smoke "--train-houses 3 --val-unseen-houses 1 --test-houses 1 --paths-per-house 4" \
                 "--train-houses 40 --val-unseen-houses 6 --test-houses 2 --paths-per-house 34 --extra-train-houses ${2:-0}")
  step "benchmark $1"
  [ -f "$1/splits.json" ] || $PY -m ver_cli.make_benchmark --out "$1" --seed 7 $houses --workers 2
}
render() {  # BENCH DATA [all]: the train and val_unseen splits rendered (36 views at 96x96, every label); in smoke
            # mode the first 2 viewpoints of each house, unless `all` (an agent reads every viewpoint's VER)
  local split limit
  limit=$(smoke "--limit 2" "")
  [ "${3:-}" = all ] && limit=""
  for split in train val_unseen; do
    step "rendering $2/$split"
    $PY -m ver_cli.render_dataset --data "$1" --split $split --out "$2/$split" --width 96 --height 96 --workers 2 $limit
  done
}
hold_out() {  # BENCH DATA: DATA/train36 and DATA/hold4, folders of links to DATA/train's files: the training houses
              # but the last 4 (splits.json order), and those 4, held out for choices (1 of 3 in smoke mode)
  local n
  n=$(smoke 1 4)
  [ -d "$2/hold4" ] && return 0
  mkdir -p "$2/train36.tmp" "$2/hold4.tmp"
  $PY - "$1" "$2" "$n" <<'PYEOF'
import json, os, sys
bench, data, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
train = json.load(open(f"{bench}/splits.json"))["train"]
for i, scan in enumerate(train):
    to = "hold4" if i >= len(train) - n else "train36"
    os.symlink(f"../train/{scan}.h5", f"{data}/{to}.tmp/{scan}.h5")
PYEOF
  mv "$2/train36.tmp" "$2/train36" && mv "$2/hold4.tmp" "$2/hold4"
}
prefill_oracle() {  # BENCH: the oracle VER of every scan, written by two processes on halves of the scans
  local half
  step "oracle VER of every viewpoint"
  for half in 0 1; do
    $PY - "$1" "$half" <<'PYEOF' &
import json, sys
from ver_model.nav_setup import oracle_features
bench, half = sys.argv[1], int(sys.argv[2])
splits = json.load(open(f"{bench}/splits.json"))
scans = sorted({s for v in splits.values() for s in v})
oracle_features(bench, scans[half::2])
PYEOF
  done
  wait
}
nav_eval() {  # BENCH RUN FEATURES NAME [FLAGS]: the agent of RUN on val_unseen of NAV_DATASET (R2R unless set), into
            # RUN/eval/NAME_metrics.*
  step "evaluating $2 as $4"
  [ -f "$2/eval/$4_metrics.json" ] || $PY -m ver_cli.evaluate --data "$1" --dataset "${NAV_DATASET:-r2r}" --split val_unseen \
      --agent ver --ckpt "$2/checkpoint.pt" --features "$3" --out "$2/eval" --name "$4" "${@:5}"
}
