#!/usr/bin/env bash
# LIBERO-Spatial in the reactivity benchmark: a scripted pick-and-place recorded on task 0's
# first five evaluation episodes (the lerobot protocol), replayed per step and in chunks of
# ten under the hold and async executors at 0, 100 and 200 ms. Then the tables. Run from
# the repository root.
set -euo pipefail
python benchmarks/libero_reactivity.py --episodes 5 --latencies 0,100,200 \
  --out leaderboards/libero_reactivity.csv --demos demos/libero_scripted_demos.hdf5
bash leaderboards/commands/tables.sh  # the tables, pages and plots
