#!/usr/bin/env bash
# The reference policies on both RoboIMI tasks, 100 seeded episodes each (seeds 0..99), and
# the tables and plot made from them. Run from the repository root.
set -euo pipefail
out=leaderboards/roboimi_reference.csv
for env in RoboIMI-PegSocket-v0 RoboIMI-Transfer-v0; do
  for policy in scripted hold random; do
    reactvla-bench run --policy "$policy" --env "$env" --episodes 100 --seed 0 --workers 2 \
      --out "$out"
  done
done
bash leaderboards/commands/tables.sh  # the tables, pages and plots
