#!/usr/bin/env bash
# The reactivity benchmark rerun on the low-dimensional reproduction's checkpoints: for
# each method and task, training seed 0's selected snapshot (reproduction_lowdim.sh), swept
# over fixed latencies of 0 to 400 ms under the hold, async and ensemble executors (rtc for
# the flow and diffusion policies) on seeds 1000..1009, 400-step episodes, beside the
# scripted expert's chunks of 8 and the hold policy. Run from the repository root after
# reproduction_lowdim.sh.
set -euo pipefail
source "$(dirname "$0")/common.sh"  # selected
out=leaderboards/reactivity_lowdim.csv
state=(--env-kwargs obs_mode=state --max-steps 400)
common=(--episodes "${EPISODES:-10}" --seed 1000 "${state[@]}"
        --latency-ms "${LATENCIES:-0,50,100,200,400}" --out "$out")
declare -A executors=([reactvla]="sync hold async ensemble rtc" [act]="sync hold async ensemble"
                      [diffusion]="sync hold async ensemble rtc")
for task in ${TASKS:-PegSocket Transfer}; do
  env=RoboIMI-$task-v1
  reactvla-bench run --policy hold --env "$env" --episodes "${EPISODES:-10}" --seed 1000 \
    "${state[@]}" --out "$out"
  # shellcheck disable=SC2086  # the executor lists split into words
  reactvla-bench sweep --policy scripted --policy-kwargs chunk=8 --env "$env" "${common[@]}" \
    --executor sync hold async ensemble
  for policy in reactvla act diffusion; do
    # shellcheck disable=SC2086
    reactvla-bench sweep --policy "$policy" \
      --checkpoint "$(selected "ck/v1/$task/$policy-state-s0")" --env "$env" \
      "${common[@]}" --executor ${executors[$policy]}
  done
done
[ -n "${TASKS:-}" ] && exit 0  # the tables once every task is done
bash leaderboards/commands/tables.sh
