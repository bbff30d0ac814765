#!/usr/bin/env bash
# The low-dimensional reproduction on RoboIMI v1 (joint state and object poses, no camera:
# each method's "state" configuration), under the protocol of the reproduction issue:
#   - demos: 50 scripted episodes per task, seeds 0..49 (demos/v1/<task>.hdf5);
#   - validation: 10 more demos, seeds 500..509, for the validation loss, and rollouts on
#     seeds 500..519 for checkpoint selection (ReactVLA and Diffusion Policy: the best
#     rollout score; ACT: the lowest validation loss, as their references select);
#   - SEEDS training seeds per method and task (default 0 1 2), STEPS_<POLICY> optimiser
#     steps each with a snapshot every EVERY steps;
#   - test: 50 episodes per selected checkpoint, seeds 1000..1049, 400 steps.
# Trainings resume from their checkpoints and evaluations from their result rows: run it
# again to go on after a stop. The tasks are independent (one result CSV each), so
# `TASKS=PegSocket ... & TASKS=Transfer ...` with OMP_NUM_THREADS=1 uses two cores. Learning
# curves (validation score against steps and wall-clock, 95 % intervals across seeds) go to
# leaderboards/curves/. Run from the repository root; checkpoints go to ck/v1/<task>/.
set -euo pipefail
source "$(dirname "$0")/common.sh"  # selected
seeds=${SEEDS:-0 1 2}
every=${EVERY:-1000}
# The budgets (about 7 CPU-hours for the 18 trainings on one core each): ACT's reference
# trains 10k steps (act imitate_episodes.py: 2000 epochs of 40 training demos at batch 8);
# ReactVLA and Diffusion Policy stop at 8000, where the 8 CPU-hour budget of the issue ends.
# A first pass at 3000 steps each (leaderboards/sizing_3000/) left every curve still rising.
declare -A steps=([reactvla]=${STEPS_REACTVLA:-8000} [diffusion]=${STEPS_DIFFUSION:-8000}
                  [act]=${STEPS_ACT:-10000})
declare -A rule=([reactvla]=rollouts [diffusion]=rollouts [act]=val_loss)
state=(--env-kwargs obs_mode=state --max-steps 400)
mkdir -p leaderboards/curves
for task in ${TASKS:-PegSocket Transfer}; do
  env=RoboIMI-$task-v1
  out=leaderboards/reproduction_lowdim_$task.csv
  [ -f "demos/v1/$task.hdf5" ] || reactvla-bench collect --env "$env" --episodes 50 \
    --max-steps 400 --image-size 96 --out "demos/v1/$task.hdf5"
  [ -f "demos/v1/$task-val.hdf5" ] || reactvla-bench collect --env "$env" --episodes 10 \
    --seed 500 --max-steps 400 --image-size 96 --out "demos/v1/$task-val.hdf5"
  reactvla-bench run --policy hold --env "$env" --episodes 50 --seed 1000 "${state[@]}" \
    --out "$out"
  reactvla-bench run --policy scripted --env "$env" --episodes 50 --seed 1000 "${state[@]}" \
    --out "$out"
  for policy in reactvla diffusion act; do
    runs=()
    for seed in $seeds; do
      dir=ck/v1/$task/$policy-state-s$seed
      runs+=(--run "$dir")
      reactvla-bench train --policy "$policy" --data "demos/v1/$task.hdf5" \
        --val-data "demos/v1/$task-val.hdf5" --out "$dir" --config state \
        --steps "${steps[$policy]}" --checkpoint-every "$every" --snapshots --seed "$seed" \
        --resume
    done
    python benchmarks/learning_curves.py --env "$env" "${runs[@]}" --val-seed 500 \
      --val-episodes 20 --rule "${rule[$policy]}" "${state[@]}" \
      --out "leaderboards/curves/${task}_${policy}_validation.csv" \
      --plot "leaderboards/curves/${task}_${policy}.png"
    for seed in $seeds; do
      reactvla-bench run --policy "$policy" \
        --checkpoint "$(selected "ck/v1/$task/$policy-state-s$seed")" --env "$env" \
        --episodes 50 --seed 1000 "${state[@]}" --out "$out"
    done
  done
done
[ -n "${TASKS:-}" ] && exit 0  # the tables once every task is done
bash leaderboards/commands/tables.sh
