#!/usr/bin/env bash
# gripper_timing.sh for the image reproduction's checkpoints (reproduction_image.sh): the
# same 10 held-out placements (seeds 5000..5009) and 200 steps, each policy on the 96x96
# frames it was trained on; Diffusion Policy as it is evaluated (10 DDIM steps) and as its
# reference samples (100 DDPM steps), then with the gripper readings shown as open for the
# first 80 steps. Run from the repository root after reproduction_image.sh.
set -euo pipefail
for task in ${TASKS:-PegSocket Transfer}; do
  ck=ck/v1/$task
  dp=(--model "diffusion=$ck/diffusion-small:sampler=ddim,inference_steps=10")
  {
    python benchmarks/gripper_timing.py --data "demos/v1/$task-heldout.hdf5" \
      --model "reactvla=$ck/reactvla-small" --model "act=$ck/act-small" "${dp[@]}" \
      --model "diffusion=$ck/diffusion-small:sampler=ddpm,inference_steps=100"
    echo
    python benchmarks/gripper_timing.py --data "demos/v1/$task-heldout.hdf5" \
      --mask-gripper-until 80 "${dp[@]}"
  } > "leaderboards/gripper_timing_image_$task.md"
done
