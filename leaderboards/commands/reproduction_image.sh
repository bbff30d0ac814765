#!/usr/bin/env bash
# The image reproduction on RoboIMI v1 at the budget this CPU allows: the "small"
# configurations (the overhead camera at 96x96, joint state, the instruction) of
# leaderboards/commands/reactivity_learned.sh, one training seed each, 1500 optimiser steps
# at batch 16 on the 50 demos (seeds 0..49), the final checkpoint (no selection: the
# budget leaves one snapshot worth keeping). Evaluated as the low-dimensional reproduction:
# 50 test episodes, seeds 1000..1049, 400 steps; Diffusion Policy samples with 10 DDIM
# steps (its paper's real-robot setting). benchmarks/gpu_reproduction.py runs the full
# protocol (validation, selection, 3 seeds) on a GPU. The reference points (hold, scripted)
# are the low-dimensional table's: the same episodes, as the observation mode changes no
# physics, without rendering frames nobody reads. Run from the repository root; it trains
# the checkpoints as reactivity_learned.sh does (the same recipe) and resumes: a training
# from its last checkpoint (one already at 1500 steps is left as it is), the evaluation
# from its result rows.
set -euo pipefail
out=leaderboards/reproduction_image.csv
common=(--episodes 50 --seed 1000 --max-steps 400 --out "$out")
for task in ${TASKS:-PegSocket Transfer}; do
  env=RoboIMI-$task-v1
  [ -f "demos/v1/$task.hdf5" ] || reactvla-bench collect --env "$env" --episodes 50 \
    --max-steps 400 --image-size 96 --out "demos/v1/$task.hdf5"
  for policy in reactvla act diffusion; do
    reactvla-bench train --policy "$policy" --data "demos/v1/$task.hdf5" \
      --out "ck/v1/$task/$policy-small" --config small --steps 1500 --batch-size 16 \
      --checkpoint-every 250 --resume
  done
  reactvla-bench run --policy reactvla --checkpoint "ck/v1/$task/reactvla-small" --env "$env" \
    "${common[@]}"
  reactvla-bench run --policy act --checkpoint "ck/v1/$task/act-small" --env "$env" \
    "${common[@]}"
  reactvla-bench run --policy diffusion --checkpoint "ck/v1/$task/diffusion-small" \
    --policy-kwargs sampler=ddim inference_steps=10 --env "$env" "${common[@]}"
done
[ -n "${TASKS:-}" ] && exit 0  # the tables once every task is done
bash leaderboards/commands/tables.sh
