#!/usr/bin/env bash
# RoboIMI v1: the reference policies on both tasks, on the evaluation placements the
# reproductions use (seeds 1000..1019), then the scripted expert on those seeds of v0 too,
# so every v0 entry has a return relative to the expert's. Run from the repository root.
set -euo pipefail
out=leaderboards/roboimi_v1_reference.csv
for env in RoboIMI-PegSocket-v1 RoboIMI-Transfer-v1; do
  for policy in scripted hold random; do
    reactvla-bench run --policy "$policy" --env "$env" --episodes 20 --seed 1000 \
      --workers 2 --out "$out"
  done
done
for env in RoboIMI-PegSocket-v0 RoboIMI-Transfer-v0; do
  reactvla-bench run --policy scripted --env "$env" --episodes 20 --seed 1000 --workers 2 \
    --out leaderboards/roboimi_reference.csv
done
bash leaderboards/commands/tables.sh  # the tables, pages and plots
