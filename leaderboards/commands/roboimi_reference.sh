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
reactvla-bench leaderboard "$out" --table roboimi --format md --out leaderboards/roboimi_reference.md
reactvla-bench leaderboard "$out" --table roboimi --format latex --out leaderboards/roboimi_reference.tex
reactvla-bench leaderboard "$out" --table roboimi --format html --out leaderboards/roboimi_reference.html \
  --plot leaderboards/roboimi_reference.png
