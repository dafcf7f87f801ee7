#!/usr/bin/env bash
# out/cue_r2r_chain.sh ARM, reconstructed from docs/notebook/RESULTS.md, "A progress cue for R4R's joined instructions
# (issue 10)" (2026-12-21), subsection "The progress cue on R2R, 60 minutes from scratch beside a control". The
# notebook runs `bash out/cue_r2r_chain.sh cue` and says what it does: "evaluate.py on R2R val_unseen, with
# --zero-visual, diag_nav.py [--first-step]", with the commands of "360 training houses"; the script was never
# committed and is lost. This is a reconstruction from the notebook's text, not the original.
#
#   bash cue_r2r_chain.sh cue     the 360-house R2R recipe from scratch with --progress-cue
#   bash cue_r2r_chain.sh ctl     the control (the recipe made again, SR 67.0: the fourth 360-house run)
# The two runs were trained before, side by side, by the section's commands (not part of this chain):
#   python scripts/train_nav.py --data out/nav40z --dataset r2r --tasks sap --features oracle \
#       --out out/runsZ/nav_oracle_no_state_60min_cue --pretrain-steps 40000 --time-limit 60 --steps 0 \
#       --no-volume-state --threads 1 --progress-cue          # the control: ..._60min_ctl, without the flag
# Not printed by the notebook (inferred): the zeroed result's name and the diagnostics' log files.
set -euo pipefail
cd "$(dirname "$0")/../../.."
ARM=${1:?usage: cue_r2r_chain.sh cue|ctl}
RUN=out/runsZ/nav_oracle_no_state_60min_$ARM

python scripts/evaluate.py --data out/nav40z --dataset r2r --split val_unseen --agent ver \
    --ckpt $RUN/checkpoint.pt --features oracle --out $RUN/eval_r2r --name ver_oracle_no_state
python scripts/evaluate.py --data out/nav40z --dataset r2r --split val_unseen --agent ver \
    --ckpt $RUN/checkpoint.pt --features oracle --out $RUN/eval_r2r --name ver_oracle_no_state_zero_visual --zero-visual
python diagnostics/diag_nav.py --ckpt $RUN/checkpoint.pt --data out/nav40z --features oracle --split val_unseen \
    --episodes 306 > $RUN/diag_val_unseen.txt
python diagnostics/diag_nav.py --ckpt $RUN/checkpoint.pt --data out/nav40z --features oracle --split val_unseen \
    --episodes 306 --first-step > $RUN/diag_first_step.txt
