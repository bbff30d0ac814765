#!/usr/bin/env bash
# The reactivity benchmark on learned policies: ReactVLA, ACT and Diffusion Policy ("small"
# configurations) trained on 50 scripted demos of RoboIMI v1 (400 steps each, seeds 0..49)
# with a CPU budget of STEPS optimiser steps at batch 16, then swept over fixed latencies of
# 0 to 400 ms under the hold, async, ensemble and rtc executors (rtc for the flow and
# diffusion policies only; Diffusion Policy samples with 10 DDIM steps) on the evaluation
# placements (seeds 1000..1009), 400-step episodes, with the hold policy and the scripted
# expert on the same episodes as the bars to clear. Then the reactivity table and plot. Run from the repository root;
# checkpoints go to ck/v1/<task>/ (not committed). The committed results were made as
#   bash leaderboards/commands/reactivity_learned.sh                       # PegSocket, 10
#   EPISODES=5 TASKS=Transfer bash leaderboards/commands/reactivity_learned.sh  # 5 each
# (the CPU budget: a Transfer episode costs about twice a PegSocket one).
set -euo pipefail
steps=${STEPS:-1500}
out=leaderboards/reactivity_learned.csv
common=(--episodes "${EPISODES:-10}" --seed 1000 --max-steps 400 --workers "${WORKERS:-1}"
        --latency-ms "${LATENCIES:-0,50,100,200,400}" --out "$out")
for task in ${TASKS:-PegSocket}; do
  env=RoboIMI-$task-v1
  [ -f "demos/v1/$task.hdf5" ] || reactvla-bench collect --env "$env" --episodes 50 \
    --max-steps 400 --image-size 96 --out "demos/v1/$task.hdf5"
  for policy in reactvla act diffusion; do
    [ -f "ck/v1/$task/$policy-small/model.safetensors" ] || reactvla-bench train \
      --policy "$policy" --data "demos/v1/$task.hdf5" --out "ck/v1/$task/$policy-small" \
      --config small --steps "$steps" --batch-size 16 --checkpoint-every 250
  done
  reactvla-bench run --policy hold --env "$env" --episodes "${EPISODES:-10}" --seed 1000 \
    --max-steps 400 --out "$out"
  reactvla-bench sweep --policy scripted --policy-kwargs chunk=8 --env "$env" "${common[@]}" \
    --executor sync hold async ensemble
  reactvla-bench sweep --policy reactvla --checkpoint "ck/v1/$task/reactvla-small" \
    --env "$env" "${common[@]}" --executor sync hold async ensemble rtc
  reactvla-bench sweep --policy act --checkpoint "ck/v1/$task/act-small" --env "$env" \
    "${common[@]}" --executor sync hold async ensemble
  reactvla-bench sweep --policy diffusion --checkpoint "ck/v1/$task/diffusion-small" \
    --policy-kwargs sampler=ddim inference_steps=10 --env "$env" "${common[@]}" \
    --executor sync hold async ensemble rtc
done
bash leaderboards/commands/tables.sh  # the tables, pages and plots
