#!/usr/bin/env bash
# Issue 31, item 7: LIBERO-Spatial task 0 (put the bowl between the plate and the ramekin on
# the plate), lerobot protocol, initial states 0..19 (seeds 1000..1019, EPISODES=20), the
# bowl shifted at a seeded step by the `displace` disturbance (reactvla_bench/envs/
# libero_wrappers/disturbances.py: step 10..25, 3..5 cm along y; the same on every point
# of a seed). The closed-loop scripted expert (experts.PickPlaceExpert: it re-reads the
# bowl and the plate at every call), chunks of 10, under hold:s=d and async:s=d at 0, 100
# and 200 ms (d = 0, 2, 4 control steps at 20 Hz); the open-loop contrast: the same expert
# planning the whole episode (280 steps) in one call at reset, sync; and, undisturbed, the
# expert at 0 ms (hold:s=d), async:s=d at 200 ms and the plan-once row (the whole
# undisturbed grid would take the run past 40 min on a 2-core VM shared with other jobs). Rows go to leaderboards/libero_disturbance.csv
# (resumable: run again after a stop), the tables to leaderboards/libero_disturbance.md,
# disturbed and undisturbed rows in tables of their own (the reactivity tables do not
# separate them). About 40 min on a 2-core CPU VM. Run from the repository root.
set -euo pipefail
export OMP_NUM_THREADS=1 MUJOCO_GL=${MUJOCO_GL:-egl}
episodes=${EPISODES:-20}
workers=${WORKERS:-2}
out=${OUT:-leaderboards/libero_disturbance.csv}
common=(--policy scripted --chunks 10 --plan-once
        --episodes "$episodes" --workers "$workers" --out "$out")
if [ -z "${TABLES_ONLY:-}" ]; then  # TABLES_ONLY=1: the tables from the rows there are
  python benchmarks/libero_reactivity.py --disturbance displace \
    --executors hold:s=d async:s=d --latencies 0,100,200 "${common[@]}"
  python benchmarks/libero_reactivity.py --disturbance none --executors hold:s=d \
    --latencies 0 "${common[@]}"
  # is async's loss at 200 ms the displacement's or the delay's?
  python benchmarks/libero_reactivity.py --disturbance none --executors async:s=d \
    --latencies 200 "${common[@]}"
fi
split=$(mktemp -d)
python - "$out" "$split" <<'PY'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1], newline="")))
for name, keep in (("disturbed", lambda r: r["disturbance"]), ("undisturbed", lambda r: not r["disturbance"])):
    with open(f"{sys.argv[2]}/{name}.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(r for r in rows if keep(r))
PY
md=${out%.csv}.md
{
  echo "<!-- leaderboards/commands/libero_disturbance.sh; $(date -u +%Y-%m-%d), $(nproc --all)-core" \
       "CPU VM ($(uname -m)), reactvla-bench $(python -c 'import reactvla_bench as r; print(r.__version__)') -->"
  for name in disturbed undisturbed; do
    echo
    echo "## LIBERO-Spatial task 0, $name: per cell, against hold"
    echo
    reactvla-bench leaderboard "$split/$name.csv" --table reactivity-cells --reference-executor hold
    echo
    echo "## LIBERO-Spatial task 0, $name: success against latency"
    echo
    reactvla-bench leaderboard "$split/$name.csv" --table reactivity --metric success
  done
  echo
  echo "## Notes"
  echo
  echo "- \`scripted-a\`: the closed-loop expert in chunks of 10; \`scripted-b\`: the same expert"
  echo "  planning the whole episode in one call at reset (chunk 280, sync: the Sync column), its"
  echo "  arm model standing in for the simulator: the open-loop contrast."
  echo "- Disturbed rows: the bowl shifted 3 to 5 cm along y at a step in 10..25, the same on"
  echo "  every row of a seed (the \`disturbance\` and \`disturbance_step\` columns of the CSV)."
  echo "- Reaction: LIBERO's suite does not measure it (its commands are end-effector deltas, with"
  echo "  no commanded path to follow; Suite.reacts_to), so the column is empty: not measured."
  echo "- Undisturbed: hold:s=d at 0 ms, async:s=d at 200 ms and the plan-once row only, to keep"
  echo "  the run near 40 min on a 2-core VM."
} > "$md"
rm -r "$split"
