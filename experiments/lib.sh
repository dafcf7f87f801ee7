# Shared by the row scripts of experiments/ (sourced, not run). Every step is skipped when its output exists, so a
# script can be run again after a stop; SMOKE=1 runs the same chain at tiny sizes (a few minutes) into out/smoke/.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY=${PY:-.venv/bin/python}
[ -x "$PY" ] || PY=python
SMOKE=${SMOKE:-0}
step() {  # a line per step into the log and the terminal
  echo "[$(date -u +%H:%M:%S)] $*"
}
prefill_oracle() {  # BENCH: the oracle VER of every scan, written by two processes on halves of the scans
  local bench=$1
  for half in 0 1; do
    $PY - "$bench" "$half" <<'PYEOF' &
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
