#!/usr/bin/env bash
# The offline diagnostic of the low-dimensional reproduction's checkpoints: open-loop action
# error on 10 held-out demos per task (seeds 5000..5009, placements neither trained nor
# validated on), against holding the current joints for each chunk of 8 and the
# placement-blind average of the 50 training demos; the whole demo, and the reach and grasp
# (the first 100 steps, where the placement decides the motion). Models: training seed 0's
# selected snapshot of each method, and Diffusion Policy's lowest-validation-loss snapshot
# under both samplers (10 DDIM steps, the state preset's; 100 DDPM steps, the reference's).
# Run from the repository root after reproduction_lowdim.sh.
set -euo pipefail
source "$(dirname "$0")/common.sh"  # selected
for task in ${TASKS:-PegSocket Transfer}; do
  env=RoboIMI-$task-v1
  [ -f "demos/v1/$task-heldout.hdf5" ] || reactvla-bench collect --env "$env" --episodes 10 \
    --seed 5000 --max-steps 400 --image-size 96 --out "demos/v1/$task-heldout.hdf5"
  # the last snapshot (its training's lowest validation loss: the loss falls to the end)
  final=$(ls -d ck/v1/"$task"/diffusion-state-s0/snapshots/step_* | sort | tail -n 1)
  python benchmarks/offline_action_error.py --data "demos/v1/$task-heldout.hdf5" \
    --train-data "demos/v1/$task.hdf5" \
    --model "reactvla=$(selected "ck/v1/$task/reactvla-state-s0")" \
    --model "act=$(selected "ck/v1/$task/act-state-s0")" \
    --model "diffusion=$(selected "ck/v1/$task/diffusion-state-s0")" --model "diffusion=$final" \
    --model "diffusion=$final:sampler=ddpm,inference_steps=100" \
    > "leaderboards/offline_diagnostic_$task.md"
done
