#!/usr/bin/env bash
# out/cue_chain.sh ARM, reconstructed from docs/notebook/RESULTS.md, "A progress cue for R4R's joined instructions
# (issue 10)" (2026-12-21). The notebook runs `bash out/cue_chain.sh cue` and says what it does: "evaluate.py on R4R
# val_unseen, with --zero-visual, r4r_stops.py, and diag_nav.py --r4r-segments on 400 val_unseen and 400 training
# episodes", with the commands of "R4R on 360 houses"; the script was never committed and is lost. This is a
# reconstruction from the notebook's text, not the original.
#
#   bash cue_chain.sh cue     the R2R agent of SR 70.6 fine-tuned on R4R with --progress-cue
#   bash cue_chain.sh ctl     its control, the same without the cue
# The two runs were trained before, side by side, by the section's train_nav.py commands (not part of this chain):
#   python scripts/train_nav.py --data out/nav40z --dataset r4r --tasks sap --features oracle \
#       --out out/runsZ/nav_oracle_no_state_r4r_ft_cue --pretrain-steps 40000 --time-limit 60 --steps 0 \
#       --no-volume-state --threads 1 --init out/runsZ/nav_oracle_no_state_60min/checkpoint.pt --progress-cue
# Not printed by the notebook (inferred): the result names and the diagnostics' log files. The random walk's prefix,
# out/runsX/baselines_r4r/random, is the notebook's (val_unseen is the same in out/nav40x and out/nav40z).
set -euo pipefail
cd "$(dirname "$0")/../../.."
ARM=${1:?usage: cue_chain.sh cue|ctl}
RUN=out/runsZ/nav_oracle_no_state_r4r_ft_$ARM
NAME=ver_oracle_no_state_r4r_ft_$ARM

python scripts/evaluate.py --data out/nav40z --dataset r4r --split val_unseen --agent ver --ckpt $RUN/checkpoint.pt \
    --features oracle --out $RUN/eval_r4r --name $NAME
python scripts/evaluate.py --data out/nav40z --dataset r4r --split val_unseen --agent ver --ckpt $RUN/checkpoint.pt \
    --features oracle --out $RUN/eval_r4r --name ${NAME}_zero_visual --zero-visual
python diagnostics/r4r_stops.py --data out/nav40z out/runsX/baselines_r4r/random $RUN/eval_r4r/$NAME
python diagnostics/diag_nav.py --ckpt $RUN/checkpoint.pt --data out/nav40z --features oracle --dataset r4r \
    --split val_unseen --episodes 400 --r4r-segments > $RUN/diag_r4r_segments_val_unseen.txt
python diagnostics/diag_nav.py --ckpt $RUN/checkpoint.pt --data out/nav40z --features oracle --dataset r4r \
    --split train --episodes 400 --r4r-segments > $RUN/diag_r4r_segments_train.txt
