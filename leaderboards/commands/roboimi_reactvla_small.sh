#!/usr/bin/env bash
# ReactVLA, "small" configuration (4 Attention-Residual blocks of width 256, the 96x96
# overhead camera through a ResNet-18-GroupNorm, learned instruction embedding), trained on
# the same 50 scripted demos as roboimi_reactvla_state.sh on 2 CPU cores with a CPU-sized
# budget, then evaluated on unseen placements (seeds 1000..1019). Run from the repository root.
set -euo pipefail
steps=${STEPS:-3000}
batch=${BATCH:-16}
for task in ${TASKS:-Transfer PegSocket}; do
  env=RoboIMI-$task-v0
  [ -f "demos/$task.hdf5" ] || reactvla-bench collect --env "$env" --episodes 50 --max-steps 400 \
    --image-size 96 --out "demos/$task.hdf5"
  reactvla-bench train --policy reactvla --data "demos/$task.hdf5" --out "ck/$task/reactvla-small" \
    --config small --steps "$steps" --batch-size "$batch" --checkpoint-every 500
  reactvla-bench run --policy reactvla --checkpoint "ck/$task/reactvla-small" --env "$env" \
    --episodes 20 --seed 1000 --workers 2 --out leaderboards/roboimi_reactvla_small.csv
  # the bar to clear, on the same placements
  reactvla-bench run --policy hold --env "$env" --episodes 20 --seed 1000 --workers 2 \
    --out leaderboards/roboimi_reactvla_small.csv
done
bash leaderboards/commands/tables.sh  # the tables, pages and plots
