#!/usr/bin/env bash
# ReactVLA, state-only configuration ("state": state + privileged object poses, no images),
# trained on 50 scripted demos of 400 steps per task on 2 CPU cores, then evaluated over 20
# seeded episodes on placements it never saw (seeds 1000..1019; the demos used seeds 0..49).
# Run from the repository root; checkpoints go to ck/<task>/reactvla-state (not committed):
# the folder name is the method name in the leaderboard.
set -euo pipefail
steps=${STEPS:-2000}
for task in Transfer PegSocket; do
  env=RoboIMI-$task-v0
  reactvla-bench collect --env "$env" --episodes 50 --max-steps 400 --image-size 96 \
    --out "demos/$task.hdf5"
  reactvla-bench train --policy reactvla --data "demos/$task.hdf5" --out "ck/$task/reactvla-state" \
    --config state --steps "$steps" --checkpoint-every 500
  reactvla-bench run --policy reactvla --checkpoint "ck/$task/reactvla-state" --env "$env" \
    --episodes 20 --seed 1000 --workers 2 --out leaderboards/roboimi_reactvla_state.csv
done
bash leaderboards/commands/tables.sh  # the tables, pages and plots
