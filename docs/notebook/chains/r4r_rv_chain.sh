#!/usr/bin/env bash
# out/r4r_rv_chain.sh SEED, reconstructed from docs/notebook/RESULTS.md, "Walking back: the revisit fusion on R4R; a
# paired sign test in the repository (issue 10)" (2026-12-21). The notebook says "`out/r4r_rv_chain.sh SEED` in the
# working copy ran the training" and prints the commands; the script was never committed and is lost. This is a
# reconstruction from the notebook's text, not the original.
#
#   bash r4r_rv_chain.sh SEED          the training, as the notebook's chain did: R4R SAP on the 1080 houses of
#                                      out/nav40w, oracle VER, no volume state, --fusion revisit (its teacher: path),
#                                      60 minutes by the clock on one thread. Seeds 0 and 1 ran side by side, then 2.
#   bash r4r_rv_chain.sh SEED eval     the section's evaluations of that run, which the notebook prints but does not
#                                      put in the chain: R4R val_seen (out/seen_scans.txt), val_unseen once, zeroed,
#                                      DUET's end rule (reported for seeds 0 and 1), r4r_stops.py, the sign test
#                                      against the random walk.
# Not printed by the notebook (inferred): the evaluations' --out and --name, the random walk's evaluation (its prefix
# out/runsW/baselines_r4r/random is the notebook's) and the making of out/seen_scans.txt.
set -euo pipefail
cd "$(dirname "$0")/../../.."
SEED=${1:?usage: r4r_rv_chain.sh SEED [eval]}
STAGE=${2:-train}
RUN=out/runsW/nav_oracle_r4r_revisit_no_state_60min_s$SEED
NAME=ver_r4r_revisit_s$SEED

if [ "$STAGE" = train ]; then
  python scripts/train_nav.py --data out/nav40w --dataset r4r --tasks sap --features oracle \
      --out $RUN --pretrain-steps 40000 --time-limit 60 --steps 0 \
      --no-volume-state --threads 1 --seed $SEED --fusion revisit          # the teacher: path (its default there)
  exit 0
fi
[ "$STAGE" = eval ] || { echo "usage: r4r_rv_chain.sh SEED [eval]" >&2; exit 2; }

[ -f out/seen_scans.txt ] || python -c "import json; print(','.join(json.load(open('out/nav40w/splits.json'))['train'][::36]))" \
    > out/seen_scans.txt
python scripts/evaluate.py --data out/nav40w --dataset r4r --split val_seen --scans "$(cat out/seen_scans.txt)" \
    --agent ver --ckpt $RUN/checkpoint.pt --features oracle --out $RUN/eval_r4r_seen --name $NAME
python scripts/evaluate.py --data out/nav40w --dataset r4r --split val_unseen \
    --agent ver --ckpt $RUN/checkpoint.pt --features oracle --out $RUN/eval_r4r --name $NAME
python scripts/evaluate.py --data out/nav40w --dataset r4r --split val_unseen --zero-visual \
    --agent ver --ckpt $RUN/checkpoint.pt --features oracle --out $RUN/eval_r4r --name ${NAME}_zero_visual
python scripts/evaluate.py --data out/nav40w --dataset r4r --split val_unseen --end-rule duet \
    --agent ver --ckpt $RUN/checkpoint.pt --features oracle --out $RUN/eval_r4r --name ${NAME}_duet
[ -f out/runsW/baselines_r4r/random_metrics.json ] || python scripts/evaluate.py --data out/nav40w --dataset r4r \
    --split val_unseen --agent random shortest --out out/runsW/baselines_r4r
python diagnostics/r4r_stops.py --data out/nav40w --split val_unseen out/runsW/baselines_r4r/random $RUN/eval_r4r/$NAME
python diagnostics/paired_sr.py $RUN/eval_r4r/${NAME}_metrics.json out/runsW/baselines_r4r/random_metrics.json
