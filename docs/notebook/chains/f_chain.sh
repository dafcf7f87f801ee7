#!/usr/bin/env bash
# out/f_chain.sh SEED MINUTES THREADS, reconstructed from docs/notebook/RESULTS.md, "The same function in two thirds
# of the time: the oracle agent at SR 73.9, 76.1 and 70.9, mean 73.6 (issue 10)" (2026-12-21). The notebook names the
# chain ("working copy, not in the repository") and prints its commands; the script itself was never committed and
# is lost. This is a reconstruction from the notebook's text, not the original.
#
# The 1080-house oracle recipe (oracle VER, no volume state, R2R SAP, the small preset) with the faster code, then
# its evaluations. The section's three runs (today's oracle navigation row):
#   bash f_chain.sh 0 60 1 & bash f_chain.sh 1 60 1 & wait     # seeds 0 and 1 side by side, one thread each
#   bash f_chain.sh 2 30 2                                       # seed 2 alone on both cores
# Needs out/nav40w ("1080 training houses"; its oracle cache written beforehand) and the runs of out/runsW to
# compare with. Not printed by the notebook: the evaluations' --out and --name for the zeroed and val_seen runs, the
# diagnostics' log files and the making of out/seen_scans.txt (marked "inferred").
set -euo pipefail
cd "$(dirname "$0")/../../.."
SEED=${1:?usage: f_chain.sh SEED MINUTES THREADS}
MINUTES=${2:?usage: f_chain.sh SEED MINUTES THREADS}
THREADS=${3:?usage: f_chain.sh SEED MINUTES THREADS}
RUN=out/runsF/nav_oracle_no_state_${MINUTES}min_s$SEED
OLD=out/runsW/nav_oracle_no_state_${MINUTES}min_s$SEED       # the same recipe with the slower code

python scripts/train_nav.py --data out/nav40w --dataset r2r --tasks sap --features oracle \
    --out $RUN --pretrain-steps 40000 --time-limit $MINUTES --steps 0 \
    --no-volume-state --threads $THREADS --seed $SEED

# R2R val_unseen (306 instructions), once, and with the features zeroed
python scripts/evaluate.py --data out/nav40w --dataset r2r --split val_unseen --agent ver \
    --ckpt $RUN/checkpoint.pt --features oracle --out $RUN/eval_r2r --name ver_oracle_no_state
python scripts/evaluate.py --data out/nav40w --dataset r2r --split val_unseen --agent ver \
    --ckpt $RUN/checkpoint.pt --features oracle --out $RUN/eval_r2r --name ver_oracle_no_state_zero_visual --zero-visual

# R2R val_seen: the 990 instructions of the 30 training houses train[::36] (inferred: how the file was made)
[ -f out/seen_scans.txt ] || python -c "import json; print(','.join(json.load(open('out/nav40w/splits.json'))['train'][::36]))" \
    > out/seen_scans.txt
python scripts/evaluate.py --data out/nav40w --dataset r2r --split val_seen --scans "$(cat out/seen_scans.txt)" \
    --agent ver --ckpt $RUN/checkpoint.pt --features oracle --out $RUN/eval_r2r_seen --name ver_oracle_no_state

# teacher-forced replays of val_unseen, and its first steps (logs inferred)
python diagnostics/diag_nav.py --ckpt $RUN/checkpoint.pt --data out/nav40w --features oracle --split val_unseen \
    --episodes 306 > $RUN/diag_val_unseen.txt
python diagnostics/diag_nav.py --ckpt $RUN/checkpoint.pt --data out/nav40w --features oracle --split val_unseen \
    --episodes 306 --first-step > $RUN/diag_first_step.txt

# the sign test against the run of the slower code with the same seed
python diagnostics/paired_sr.py $OLD/eval_r2r/ver_oracle_no_state_metrics.json \
    $RUN/eval_r2r/ver_oracle_no_state_metrics.json
