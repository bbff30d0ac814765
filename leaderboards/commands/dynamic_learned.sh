#!/usr/bin/env bash
# Issue 31, item 4: the known effect (real-time chunking beating naive async under delay),
# measured on the dynamic RoboIMI tasks. A flow policy (ReactVLA, at 2 and at 5 sampling
# steps: the paper's simulation and robot settings) and Diffusion Policy (DDIM, 10 steps),
# trained in their "state" configurations, swept at the full predicted horizon (ReactVLA
# H = 16; DP H = 15: its executable actions start at index n_obs - 1 = 1 of 16) over
# d = 0..4 control steps and two execution horizons (s = max(1, d) and s = H / 2), with
# soft-masked RTC, hard masking and naive async on 100 paired seeds (3000..3099); the
# closed-loop scripted expert beside them at the same cells.
#   - demos: 100 closed-loop expert episodes per task (seeds 0..99), 10 for validation
#     (500..509);
#   - training: ReactVLA STEPS optimiser steps (default 8000, as reproduction_lowdim.sh: NOT
#     a converged budget, see issue 32), a snapshot every 1000, training seed 0; the snapshot
#     with the best validation rollouts (seeds 500..519) is selected
#     (benchmarks/learning_curves.py). Diffusion Policy, which at 8000 steps fails every
#     validation rollout, trains until its stopping rule says it converged
#     (benchmarks/train_until_converged.py: a snapshot every 2000 steps on a cosine schedule
#     of DP_BUDGET = 60000, each scored by 20 validation rollouts, the validation loss and
#     the offline error of DDIM-10 against DDPM-100 on 3 validation demos), into
#     ck/dynamic/<task>/diffusion-state-s0-eps, with range_eps=0.001: at the reference's
#     1e-4 the idle arm's readings, which wander by up to 4e-4 rad, are scaled by up to 1e4
#     and the policy fails every rollout (docs/plans/reactivity.md, "Why Diffusion Policy
#     never succeeded"; that run's curve: leaderboards/curves/dynamic_PickJump_diffusion_*);
#     with --prune its folder keeps the resume state, the figures and the one snapshot
#     the rule selects so far (about 90 MB): committed (git add -f) at a stop where the run
#     has not ended, so that the next machine goes on from it;
#   - gate: sync success on 3000..3099 first; below 20 % the executors are not swept and
#     leaderboards/dynamic_learned_<task>_gate.md says so (a DP sweep costs hours of CPU);
#   - POLICIES (default "reactvla diffusion") picks which learned policies train and sweep;
#   - BATCH (default 1): the learned policies' episodes played at once (run --batch-episodes,
#     several times faster on a CPU: benchmarks/batch_episodes.py), in their sweeps and in
#     Diffusion Policy's validation rollouts; each row is that of the episode alone with
#     batch_rows=BATCH (a different rounding of the same policy: its rows pair and compare
#     as any other's);
#   - DP_KWARGS (with DP_TAG, the run folder's suffix) trains and sweeps a Diffusion Policy
#     ablation instead (issue 32), its settings added to range_eps, e.g. DP_TAG=margin
#     DP_KWARGS="action_margin=0.1 action_margin_dims=[7,15]" into
#     ck/dynamic/<task>/diffusion-state-s0-eps-margin;
# Everything resumes: trainings from their checkpoints, runs from their rows. Run from the
# repository root; TASKS="PickJump" ... & TASKS="PegMoving" ... with OMP_NUM_THREADS=1 uses
# two cores. Checkpoints go to ck/dynamic/<task>/. The tasks: Pick-Jump (the box jumps before
# the grasp), Catch (the cylinder rolls) and Peg-Moving (the socket moves all episode: the one
# task whose expert loses success within d <= 4, README "Dynamic tasks"; ReactVLA at this
# budget fails its gate there).
set -euo pipefail
source "$(dirname "$0")/common.sh"  # selected
steps=${STEPS:-8000}
dp_budget=${DP_BUDGET:-60000}
read -ra dp_kwargs <<< "${DP_KWARGS:-}"
if [ ${#dp_kwargs[@]} -gt 0 ] && [ -z "${DP_TAG:-}" ]; then
  echo "error: DP_KWARGS needs DP_TAG, the suffix of the ablation's run folder" >&2; exit 2
fi
episodes=${EPISODES:-100}
state=(--env-kwargs obs_mode=state)
mkdir -p demos/dynamic leaderboards/curves
# a sweep whose episodes include a fault (exit status 3: its rows hold the errors) lets the
# others go on; the script's own exit status is then 3 (--retry-errors plays them again)
faults=0
sweep_rows() { reactvla-bench sweep "$@" || { local rc=$?; [ "$rc" -eq 3 ] || exit "$rc"; faults=3; }; }
for task in ${TASKS:-PickJump Catch PegMoving}; do
  env=RoboIMI-$task-v1
  out=leaderboards/dynamic_learned_$task.csv
  [ -f "demos/dynamic/$task.hdf5" ] || reactvla-bench collect --env "$env" --episodes 100 \
    --image-size 96 --out "demos/dynamic/$task.hdf5"
  [ -f "demos/dynamic/$task-val.hdf5" ] || reactvla-bench collect --env "$env" --episodes 10 \
    --seed 500 --image-size 96 --out "demos/dynamic/$task-val.hdf5"
  # the training run of a policy on this task
  run_of() { if [ "$1" = diffusion ]; then
               echo "ck/dynamic/$task/diffusion-state-s0-eps${DP_TAG:+-$DP_TAG}"
             else echo "ck/dynamic/$task/$1-state-s0"; fi; }
  for policy in ${POLICIES:-reactvla diffusion}; do
    dir=$(run_of "$policy")
    # a run whose snapshot is selected is done: its selected snapshot, selected.json and
    # training log are committed (git add -f), so a fresh clone sweeps without retraining
    [ -f "$dir/selected.json" ] && [ -d "$(selected "$dir")" ] && continue
    if [ "$policy" = diffusion ]; then
      python benchmarks/train_until_converged.py --policy diffusion \
        --data "demos/dynamic/$task.hdf5" --val-data "demos/dynamic/$task-val.hdf5" \
        --out "$dir" --config state --env "$env" "${state[@]}" --val-seed 500 \
        --val-episodes 20 --every 2000 --budget "$dp_budget" --offline-demos 3 \
        --batch-episodes "${BATCH:-1}" --prune \
        --config-kwargs range_eps=0.001 ${dp_kwargs[@]+"${dp_kwargs[@]}"}
      continue
    fi
    reactvla-bench train --policy "$policy" --data "demos/dynamic/$task.hdf5" \
      --val-data "demos/dynamic/$task-val.hdf5" --out "$dir" --config state \
      --steps "$steps" --checkpoint-every 1000 --snapshots --seed 0 --resume
    python benchmarks/learning_curves.py --env "$env" --run "$dir" --val-seed 500 \
      --val-episodes 20 --rule rollouts "${state[@]}" \
      --out "leaderboards/curves/dynamic_${task}_${policy}_validation.csv" \
      --plot "leaderboards/curves/dynamic_${task}_${policy}.png"
  done
  sweep=(--env "$env" --delay-steps 0,1,2,3,4 --execute-horizon d,H/2 --episodes "$episodes"
         --seed 3000 "${state[@]}" --out "$out")
  gate=${out%.csv}_gate.md
  [ -f "$gate" ] || printf '%s\n\n' "# The gate of $task: sync success (%) on seeds 3000..3099" \
    > "$gate"
  # learned_sweep POLICY CHECKPOINT H KEY=VALUE...: the sync cell first; the executors only
  # where sync succeeds on at least 20 % of the seeds (below that the comparison is
  # uninformative, and a DP sweep costs hours of CPU), each verdict a line of $gate
  # a gate's verdict, once however often the script resumes
  verdict() { grep -qxF -- "$1" "$gate" || echo "$1" >> "$gate"; }
  learned_sweep() {
    local policy=$1 checkpoint=$2 horizon=$3 rate
    shift 3
    sweep_rows --policy "$policy" --checkpoint "$checkpoint" --policy-kwargs "$@" \
      --chunk-horizon "$horizon" --executor sync "${sweep[@]}" --batch-episodes "${BATCH:-1}"
    rate=$(python - "$out" "$policy" "$checkpoint" "$@" <<'PY'
import csv, json, sys
path, policy, checkpoint, *pairs = sys.argv[1:]
want = dict(pair.split("=", 1) for pair in pairs)
rows = [r for r in csv.DictReader(open(path, newline=""))
        if r["policy"] == policy and r["checkpoint"] == checkpoint
        and (r["timing_mode"] or "sync") == "sync"
        and {k: str(v) for k, v in json.loads(r["policy_kwargs"] or "{}").items()} == want]
print(f"{100 * sum(int(r['success']) for r in rows) / max(1, len(rows)):.0f}")
PY
)
    if [ "$rate" -ge 20 ]; then
      verdict "- $policy $*: $rate, swept"
      sweep_rows --policy "$policy" --checkpoint "$checkpoint" \
        --policy-kwargs "$@" --chunk-horizon "$horizon" --executor sync async rtc hard \
        "${sweep[@]}" --batch-episodes "${BATCH:-1}"
    else
      verdict "- $policy $*: $rate (< 20), not swept: uninformative"
    fi
  }
  for policy in ${POLICIES:-reactvla diffusion}; do
    checkpoint=$(selected "$(run_of "$policy")")
    if [ "$policy" = reactvla ]; then
      for k in 2 5; do
        learned_sweep reactvla "$checkpoint" 16 n_action_steps=16 inference_steps=$k
      done
    else
      learned_sweep diffusion "$checkpoint" 15 n_action_steps=15 sampler=ddim inference_steps=10
    fi
  done
  sweep_rows --policy scripted --policy-kwargs replan=True chunk=16 \
    --chunk-horizon 16 --executor sync async hold "${sweep[@]}"
  reactvla-bench leaderboard "$out" --table reactivity --metric success \
    --out "${out%.csv}.md"
  reactvla-bench leaderboard "$out" --table reactivity-cells --out "${out%.csv}_cells.md"
  runs=()
  for policy in ${POLICIES:-reactvla diffusion}; do runs+=("$(run_of "$policy")"); done
  for table in "${out%.csv}.md" "${out%.csv}_cells.md"; do training_note "${runs[@]}" >> "$table"; done
  # the comparison itself: soft RTC, hard masking and naive async paired seed by seed at
  # each delay, with 95 % intervals, at each execution horizon swept (s = d; s = H / 2: 8
  # for ReactVLA's H = 16, 7 for Diffusion Policy's 15)
  differences=${out%.csv}_differences.md
  printf '%s\n\n' "# $task: paired differences between executors (success, points of %)" \
    > "$differences"
  for s in d 8 7; do
    for pair in "rtc hard" "rtc async" "hard async"; do
      read -r b a <<< "$pair"
      table=$(python benchmarks/executor_difference.py "$out" --executors "$b:s=$s" "$a:s=$s") \
        && printf '%s\n\n' "$table" >> "$differences"
    done
  done
done
exit "$faults"
