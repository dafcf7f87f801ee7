#!/usr/bin/env bash
# out/speed_val.sh, reconstructed from docs/notebook/RESULTS.md, "Fewer views at the same 58 minutes: 12 and 18 of the
# 36 (issue 11)" (2026-12-24). The notebook runs `bash out/speed_val.sh` for two things: "the recipe's training step on
# today's machine (... the first 30 steps of `train_perception.py`, seconds between steps 10 and 30) takes 4.95 s on 36
# views and 3.15 s on 18", and, "after the speed runs above: `eval_perception.py --ckpt
# out/runsH2/perception/checkpoint_read.pt --data out/pdata40p/val_unseen --out out/runsH2/perception/eval
# --zero-images`, then the same with `--export-features`"; the script was never committed and is lost. This is a
# reconstruction from the notebook's text, not the original.
#
# Inferred: the speed runs' data (train36) and folders (out/speed_views36, out/speed_views18), reading the seconds
# from the runs' log.jsonl (its time_s, logged every 10 steps), and the export's folder (today's eval_perception.py
# keeps an evaluation and a feature export in separate folders).
set -euo pipefail
cd "$(dirname "$0")/../../.."
RECIPE="model.depth_input=true model.depth_cue=true model.backbone_stride=4 model.image_semantic=true \
model.surface_lift=true model.det_seeds=heatmap model.colour_skip=true model.occupancy_split=true \
loss.class_weights=enet loss.enet_c=1.02 train.warmup=20 train.schedule=cosine"

for k in 1 2; do      # 36 views, then 18
  D=out/speed_views$((36 / k))/perception
  python scripts/train_perception.py --config small --data out/pdata40p/train36 --out $D --fresh \
      $RECIPE model.heading_stride=$k train.steps=30
  python -c "import json; t = {d['step']: d['time_s'] for d in map(json.loads, open('$D/log.jsonl'))}
print('$((36 / k)) views: %.2f s a step (steps 10 to 30)' % ((t[30] - t[10]) / 20))"
done

R=out/runsH2/perception
python scripts/eval_perception.py --ckpt $R/checkpoint_read.pt --data out/pdata40p/val_unseen --out $R/eval --zero-images
python scripts/eval_perception.py --ckpt $R/checkpoint_read.pt --data out/pdata40p/val_unseen --out $R/features_val_unseen \
    --export-features
