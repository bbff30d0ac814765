#!/usr/bin/env bash
# The reactivity benchmark's reference curves: the scripted expert on both RoboIMI v1 tasks,
# per step (chunk 1) and chunked (chunk 10), under the hold, async, ensemble and blend
# executors at fixed latencies of 0 to 400 ms, on the evaluation placements (seeds
# 1000..1004; the committed file holds 1000..1009 for Peg-in-Socket's hold points, per step
# and in chunks; every point the same seeds). Then the reactivity table and plot.
# Run from the repository root.
set -euo pipefail
out=leaderboards/reactivity_scripted.csv
for env in RoboIMI-PegSocket-v1 RoboIMI-Transfer-v1; do
  for chunk in 1 10; do
    reactvla-bench sweep --policy scripted --policy-kwargs chunk=$chunk --env "$env" \
      --episodes ${EPISODES:-5} --seed 1000 --workers ${WORKERS:-1} \
      --latency-ms 0,20,50,100,200,400 --executor hold async ensemble blend --out "$out"
  done
done
bash leaderboards/commands/tables.sh  # the tables, pages and plots
