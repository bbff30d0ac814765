#!/usr/bin/env bash
# When the low-dimensional reproduction's policies close their grippers in closed loop,
# against the expert, on the 10 held-out placements of offline_diagnostic.sh (seeds
# 5000..5009), 200 steps: training seed 0's selected snapshots of ReactVLA and ACT, and
# Diffusion Policy's last snapshot under both samplers; then ReactVLA and Diffusion Policy
# again with the gripper readings shown as open for the first 80 steps (the expert first
# closes a gripper at step 90 on both tasks). Run from the repository root after
# reproduction_lowdim_seed0.sh (or reproduction_lowdim.sh).
set -euo pipefail
source "$(dirname "$0")/common.sh"  # selected
for task in ${TASKS:-PegSocket Transfer}; do
  reactvla=$(selected "ck/v1/$task/reactvla-state-s0")
  final=$(ls -d ck/v1/"$task"/diffusion-state-s0/snapshots/step_* | sort | tail -n 1)
  common=(--data "demos/v1/$task-heldout.hdf5" --env-kwargs obs_mode=state)
  dp=(--model "diffusion=$final" --model "diffusion=$final:sampler=ddpm,inference_steps=100")
  {
    python benchmarks/gripper_timing.py "${common[@]}" --model "reactvla=$reactvla" \
      --model "act=$(selected "ck/v1/$task/act-state-s0")" "${dp[@]}"
    echo
    python benchmarks/gripper_timing.py "${common[@]}" --mask-gripper-until 80 \
      --model "reactvla=$reactvla" "${dp[@]}"
  } > "leaderboards/gripper_timing_$task.md"
done
