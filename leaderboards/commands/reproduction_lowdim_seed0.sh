#!/usr/bin/env bash
# Training seed 0 of the low-dimensional reproduction trained again from scratch, on a machine
# that no longer holds the checkpoints of reproduction_lowdim.sh (they are not committed):
# the same demos, recipe, budgets and seed. The diagnostics that read checkpoints run on
# these. Per task:
#   - the three trainings as in reproduction_lowdim.sh (seed 0, a snapshot every 1000 steps);
#   - selection by the same rules, with its own validation rollouts (seeds 500..519) in
#     leaderboards/curves/<task>_<policy>_s0_retrained_validation.csv;
#   - the test (50 episodes, seeds 1000..1049) of each selected snapshot in
#     leaderboards/reproduction_lowdim_s0_retrained_<task>.csv: set beside the first seed 0's
#     rows, this is how far a second training of the same recipe moves a test score;
#   - then offline_diagnostic.sh and reactivity_lowdim.sh on these checkpoints, and Diffusion
#     Policy with its reference sampler (100 DDPM steps) on the 50 test episodes.
# Bit-identical weights are not to be expected on another CPU (a float reduction order is
# enough), so the snapshots' digests differ from the first training's. The tasks are
# independent: `TASKS=PegSocket ... & TASKS=Transfer ...` with OMP_NUM_THREADS=1 uses two
# cores. Run from the repository root; it resumes like reproduction_lowdim.sh.
set -euo pipefail
source "$(dirname "$0")/common.sh"  # selected
declare -A steps=([reactvla]=${STEPS_REACTVLA:-8000} [diffusion]=${STEPS_DIFFUSION:-8000}
                  [act]=${STEPS_ACT:-10000})
declare -A rule=([reactvla]=rollouts [diffusion]=rollouts [act]=val_loss)
state=(--env-kwargs obs_mode=state --max-steps 400)
for task in ${TASKS:-PegSocket Transfer}; do
  env=RoboIMI-$task-v1
  for split in ":0:50" "-val:500:10" "-heldout:5000:10"; do
    IFS=: read -r suffix seed count <<< "$split"
    [ -f "demos/v1/$task$suffix.hdf5" ] || reactvla-bench collect --env "$env" \
      --episodes "$count" --seed "$seed" --max-steps 400 --image-size 96 \
      --out "demos/v1/$task$suffix.hdf5"
  done
  for policy in act reactvla diffusion; do
    dir=ck/v1/$task/$policy-state-s0
    reactvla-bench train --policy "$policy" --data "demos/v1/$task.hdf5" \
      --val-data "demos/v1/$task-val.hdf5" --out "$dir" --config state \
      --steps "${steps[$policy]}" --checkpoint-every 1000 --snapshots --seed 0 --resume
    python benchmarks/learning_curves.py --env "$env" --run "$dir" --val-seed 500 \
      --val-episodes 20 --rule "${rule[$policy]}" "${state[@]}" \
      --out "leaderboards/curves/${task}_${policy}_s0_retrained_validation.csv"
    reactvla-bench run --policy "$policy" --checkpoint "$(selected "$dir")" --env "$env" \
      --episodes 50 --seed 1000 "${state[@]}" \
      --out "leaderboards/reproduction_lowdim_s0_retrained_$task.csv"
  done
  TASKS=$task bash leaderboards/commands/offline_diagnostic.sh
  TASKS=$task bash leaderboards/commands/reactivity_lowdim.sh
  # Diffusion Policy as its reference samples (100 DDPM steps), on all 50 test episodes
  OUT=leaderboards/reproduction_lowdim_s0_retrained_$task.csv SEEDS=0 EPISODES=50 \
    TASKS=$task bash leaderboards/commands/reproduction_lowdim_ddpm.sh
done
[ -n "${TASKS:-}" ] && exit 0  # the tables once every task is done
bash leaderboards/commands/tables.sh
