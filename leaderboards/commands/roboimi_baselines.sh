#!/usr/bin/env bash
# ACT and Diffusion Policy, "small" configurations, trained on the same 50 scripted demos and
# with the same budget (STEPS optimiser steps at batch BATCH) as the small ReactVLA
# (roboimi_reactvla_small.sh), then evaluated on the same unseen placements (seeds
# 1000..1019). Diffusion Policy samples with 100 DDPM steps, its paper's setting, and again
# with 10 DDIM steps. Then the reproduction table of the three. Run from the repository root.
set -euo pipefail
steps=${STEPS:-3000}
batch=${BATCH:-16}
out=leaderboards/roboimi_baselines.csv
for task in ${TASKS:-Transfer PegSocket}; do
  env=RoboIMI-$task-v0
  [ -f "demos/$task.hdf5" ] || reactvla-bench collect --env "$env" --episodes 50 --max-steps 400 \
    --image-size 96 --out "demos/$task.hdf5"
  for policy in ${POLICIES:-act diffusion}; do
    reactvla-bench train --policy "$policy" --data "demos/$task.hdf5" \
      --out "ck/$task/$policy-small" --config small --steps "$steps" --batch-size "$batch" \
      --checkpoint-every 500
    reactvla-bench run --policy "$policy" --checkpoint "ck/$task/$policy-small" --env "$env" \
      --episodes 20 --seed 1000 --workers 2 --out "$out"
    if [ "$policy" = diffusion ]; then  # and with the fast sampler, as a second method
      reactvla-bench run --policy diffusion --checkpoint "ck/$task/diffusion-small" --env "$env" \
        --episodes 20 --seed 1000 --workers 2 --out "$out" \
        --policy-kwargs sampler=ddim inference_steps=10
    fi
  done
done
bash leaderboards/commands/tables.sh  # the tables, pages and plots
