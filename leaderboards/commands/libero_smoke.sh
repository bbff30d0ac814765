#!/usr/bin/env bash
# LIBERO end to end, as a smoke test of the suite runs and the LIBERO table (not a result:
# LIBERO's demonstrations cannot be downloaded where this ran). The random policy on every
# LIBERO-Spatial task, and an untrained small ReactVLA (one optimiser step on a synthetic
# file in LIBERO's HDF5 layout) on tasks 0 and 1. Run from the repository root.
set -euo pipefail
PYTHONPATH=tests python -c "from libero_data import write_libero_hdf5; \
write_libero_hdf5('demos/libero_synthetic.hdf5', demos=2, steps=24, size=128)"
reactvla-bench train --policy reactvla --data demos/libero_synthetic.hdf5 \
  --out ck/libero/reactvla-small-untrained --config small --steps 1 \
  --config-kwargs "cameras=['agentview','wrist']"
out=leaderboards/libero_smoke.csv
reactvla-bench run --policy random --env LIBERO-Spatial-v0 --episodes 1 --out $out
reactvla-bench run --policy reactvla --checkpoint ck/libero/reactvla-small-untrained \
  --env LIBERO-Spatial-v0 --task-ids 0,1 --episodes 2 --out $out
bash leaderboards/commands/tables.sh  # the tables, pages and plots
