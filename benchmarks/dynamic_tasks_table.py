"""The table of issue 31, item 1: the scripted expert's success against the delay d, per
task and executor, from the rows of ``leaderboards/commands/dynamic_tasks.sh``.

    python benchmarks/dynamic_tasks_table.py leaderboards/dynamic_tasks.csv \
        --out leaderboards/dynamic_tasks.md

A row per (task, executor): the success rate with its 95 % Wilson interval at each delay,
the closed-loop expert in sync (chunks of 1: replanning every step) and the plan-once
expert (one call at reset); then the paired difference d = 0 minus d = max (per seed, with a
paired-bootstrap 95 % interval), and the issue's three criteria checked on the rows:
success at d = 0 >= 95 %, falling with d (every step of the d grid no higher than the one
before it, within one episode, and d = 0 minus d = max above 0 with its interval),
plan-once <= 20 %; and item 2 on the same rows: every row
of a seed (every executor, delay and chunk) has one planned disturbance, applied at one
step.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from reactvla_bench.leaderboard import read
from reactvla_bench.stats import paired_bootstrap, wilson_interval


def rate(rows) -> str:
    wins, n = sum(int(r["success"]) for r in rows), len(rows)
    if not n:
        return "--"
    low, high = wilson_interval(wins, n)
    return f"{100 * wins / n:.0f} [{100 * low:.0f}, {100 * high:.0f}] (n={n})"


def pairing(rows) -> list[str]:
    """Per task: the seeds whose rows disagree on the planned disturbance or on the step it
    was applied at (none, where the disturbance pairs), and one seed's realisation."""
    seeds: dict[tuple, list] = defaultdict(list)
    for row in rows:
        seeds[(row["env_id"], row["seed"])].append(row)
    out = []
    for env in sorted({env for env, _ in seeds}):
        mine = {seed: members for (e, seed), members in seeds.items() if e == env}
        planned = [s for s, m in mine.items() if len({r.get("disturbance") for r in m}) > 1]
        applied = [s for s, m in mine.items()
                   if len({r.get("disturbance_step") for r in m}) > 1]
        first = min(mine, key=int)
        example = mine[first][0].get("disturbance") or "none"
        out.append(f"- {env}: {len(mine)} seeds, {sum(map(len, mine.values()))} rows; seeds "
                   f"whose rows differ in the planned disturbance: {len(planned)}, in the "
                   f"step it was applied at: {len(applied)} (seed {first}: {example}, at "
                   f"step {mine[first][0].get('disturbance_step') or '--'})")
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    rows = read([args.results])
    cells: dict[tuple, list] = defaultdict(list)
    sync: dict[tuple, list] = defaultdict(list)
    for row in rows:
        kwargs = json.loads(row.get("policy_kwargs") or "{}")
        env = row["env_id"]
        if row["timing_mode"] == "sync":
            kind = "closed loop, chunk 1" if kwargs.get("chunk") == 1 else "plan once"
            sync[(env, kind)].append(row)
        else:
            d = int(row["latency_model"].partition(":")[2])
            cells[(env, row["executor"].partition(":")[0], d)].append(row)
    delays = sorted({d for _, _, d in cells})
    envs = sorted({env for env, _, _ in cells} | {env for env, _ in sync})
    lines = [f"# The scripted expert against delay (issue 31, item 1): {args.results}", "",
             "Success (%) with 95 % Wilson intervals; d in control steps (20 ms each); "
             "executors with s = max(1, d) and chunks of max(1, 2d). Sync: the simulation "
             "waits; plan once: one call at reset.", "",
             "| task | executor | " + " | ".join(f"d={d}" for d in delays)
             + f" | d=0 - d={delays[-1] if delays else ''} |",
             "|---|---|" + "---:|" * (len(delays) + 1)]
    checks = []
    for env in envs:
        for executor in ("hold", "async"):
            row_cells = [rate(cells.get((env, executor, d), [])) for d in delays]
            first, last = cells.get((env, executor, delays[0]), []), cells.get(
                (env, executor, delays[-1]), [])
            by_seed = {r["seed"]: int(r["success"]) for r in last}
            diffs = np.array([100.0 * (int(r["success"]) - by_seed[r["seed"]]) for r in first
                              if r["seed"] in by_seed])
            diff, low = "--", 0.0
            if diffs.size:
                low, high = paired_bootstrap(diffs, 0, 2000)
                diff = f"{diffs.mean():+.0f} [{low:+.0f}, {high:+.0f}]"
            lines.append(f"| {env} | {executor} | " + " | ".join(row_cells) + f" | {diff} |")
            means = [np.mean([int(r["success"]) for r in cells[(env, executor, d)]])
                     for d in delays if cells.get((env, executor, d))]
            n = max(1, len(first))
            # never rising by more than an episode, and lower at the largest d than at 0,
            # the paired interval of the difference above 0
            falls = all(b <= a + 1.0 / n for a, b in zip(means, means[1:], strict=False)) \
                and low > 0
            checks.append(f"- {env} {executor}: success at d=0 "
                          f"{100 * means[0]:.0f} % ({'>=' if means and means[0] >= 0.95 else '<'}"
                          f" 95 %); falls with d: {'yes' if falls else 'no'}"
                          if means else f"- {env} {executor}: no rows")
        for kind in ("closed loop, chunk 1", "plan once"):
            lines.append(f"| {env} | sync, {kind} | {rate(sync.get((env, kind), []))} |"
                         + " |" * len(delays))
        once = sync.get((env, "plan once"), [])
        if once:
            share = np.mean([int(r["success"]) for r in once])
            checks.append(f"- {env} plan once: {100 * share:.0f} % "
                          f"({'<=' if share <= 0.2 else '>'} 20 %)")
    text = "\n".join(lines + ["", "Criteria (issue 31, item 1):", *checks, "",
                              "Pairing (issue 31, item 2):", *pairing(rows)]) + "\n"
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
