#!/usr/bin/env bash
# Diffusion Policy of the low-dimensional reproduction, sampled as its reference samples:
# DDPM with 100 steps. reproduction_lowdim.sh evaluates it with 10 DDIM steps (the state
# preset's sampler); offline, on held-out demos, those 10 DDIM steps gave 2.7 times the joint
# error of 100 DDPM steps in the 3000-step sizing pass (benchmarks/offline_action_error.py).
# Each seed's lowest-validation-loss snapshot (from its training/log.csv) on the first
# EPISODES (20) of the test seeds (a 100-step sampler costs ten times the 10-step one), its
# 100 network evaluations a call batched over 8 workers that share one policy
# (--shared-policy). The rows go to the low-dimensional result files (OUT, with one task),
# a method of their own by their policy overrides. Run from the repository root after
# reproduction_lowdim.sh.
set -euo pipefail
for task in ${TASKS:-PegSocket Transfer}; do
  for seed in ${SEEDS:-0 1 2}; do
    dir=ck/v1/$task/diffusion-state-s$seed
    step=$(python -c "import csv, sys; rows = [r for r in csv.DictReader(open(sys.argv[1]))
if r['val_loss']]; print(min(rows, key=lambda r: float(r['val_loss']))['step'])" \
      "$dir/training/log.csv")
    reactvla-bench run --policy diffusion \
      --checkpoint "$(printf '%s/snapshots/step_%06d' "$dir" "$step")" \
      --policy-kwargs sampler=ddpm inference_steps=100 --env "RoboIMI-$task-v1" \
      --episodes "${EPISODES:-20}" --seed 1000 --env-kwargs obs_mode=state --max-steps 400 \
      --workers "${WORKERS:-8}" --shared-policy \
      --out "${OUT:-leaderboards/reproduction_lowdim_$task.csv}"
  done
done
[ -n "${TASKS:-}" ] && exit 0  # the tables once every task is done
bash leaderboards/commands/tables.sh
