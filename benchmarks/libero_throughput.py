"""Observations per second per LIBERO worker with an instant policy, and what they make of
LIBERO's 2,000-episode protocol on N machines of C cores.

    python benchmarks/libero_throughput.py --steps 100 --workers 1 2

Plays the ``hold`` policy (no compute, one call per control step) through the harness on
LIBERO-Spatial task 0 with the protocol's observation (two 256x256 cameras and the state),
as ``run`` would, with 1 and then W workers (one episode of ``--steps`` steps each); a
worker's rate is one observation per control step over the step's env and policy time
(the reset and the protocol's settling steps left out). Then the projection: the protocol
is 4 suites x 10 tasks x 50 episodes, at most 220/280/300/520 steps per episode (LIBERO's
step limits for Spatial, Object, Goal and 10), and the wall clock is the total steps over
the slower of two rates, the envs' (workers x the measured rate) and the policy's (its
observations/s, given with --policy-rate, once per machine or for one GPU server). Without a
GPU (``--policy-ms MS --chunk K``: a measured call of MS ms on one core, for K control
steps) every core runs its env and its own copy of the policy, so a core gives
1 / (1 / rate + MS / 1000 / K) observations/s. ``--per-worker R`` projects from a rate
measured before instead of measuring it again.
vla-evaluation-harness reports 11.2 observations/s for one shard and 486/s for its batched
H100 server: their figures, quoted, not measured here.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

from stamp import stamp

from reactvla_bench.evaluate import RunConfig, evaluate

EPISODES = 2000  # 4 suites x 10 tasks x 50 (LIBERO's protocol)
STEP_LIMITS = {"Spatial": 220, "Object": 280, "Goal": 300, "10": 520}  # per suite
THEIRS_SHARD, THEIRS_SERVER = 11.2, 486.0  # vla-evaluation-harness's README figures


def worker_rates(env_id: str, steps: int, workers: int, folder: Path) -> list[float]:
    report = evaluate(RunConfig(policy="hold", env_id=env_id, episodes=workers, seed=0,
                                workers=workers, max_steps=steps, task_ids=(0,),
                                env_kwargs={"obs_mode": "pixels", "image_size": 256},
                                out=str(folder / f"w{workers}.csv")))
    # steady state: a control step's env time plus the policy's, per step (the episode's
    # reset and the protocol's settling steps are left out)
    return [1000.0 / (float(row["env_step_ms_mean"]) + float(row["amortized_latency_ms"]))
            for row in report.rows if not row["error"]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="LIBERO-Spatial-v0")
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--machines", type=int, nargs="+", default=[1, 10, 50])
    parser.add_argument("--cores", type=int, default=16, help="C: cores per machine")
    parser.add_argument("--policy-rate", type=float, nargs="+", default=[30.0, THEIRS_SERVER],
                        help="policy observations/s to project with (CPU per machine, "
                             "or one GPU server)")
    parser.add_argument("--policy-ms", type=float, nargs="*", default=[],
                        help="CPU-only rows: a policy call's measured ms on one core")
    parser.add_argument("--chunk", type=int, default=8, help="control steps per policy call")
    parser.add_argument("--per-worker", type=float, default=None,
                        help="one worker's obs/s measured before (no measurement then)")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="libero-throughput-"))
    print(stamp("LIBERO throughput", f"{args.env} task 0", "hold policy",
                "2 cameras 256x256", f"{args.steps} steps per episode"))
    print("| workers | obs/s per worker (median) | obs/s in all | "
          f"vs vla-evaluation-harness's {THEIRS_SHARD} per shard |")
    print("|---:|---:|---:|---:|")
    per_worker = args.per_worker
    for workers in args.workers if per_worker is None else []:
        rates = worker_rates(args.env, args.steps, workers, folder)
        median = statistics.median(rates)
        per_worker = per_worker or median  # one worker alone: the rate to project with
        print(f"| {workers} | {median:.2f} | {sum(rates):.2f} | {median / THEIRS_SHARD:.2f}x |")
    total_steps = EPISODES / len(STEP_LIMITS) * sum(STEP_LIMITS.values())  # every step used
    print(f"\nprojection: {EPISODES} episodes, at most {total_steps:,.0f} steps; one worker "
          f"per core at {per_worker:.2f} obs/s ("
          f"{'measured above' if args.per_worker is None else 'given'}, one worker alone)")
    print("| machines x cores | envs obs/s | policy obs/s | bound | hours |")
    print("|---|---:|---:|---|---:|")
    for machines in args.machines:
        envs = machines * args.cores * per_worker
        for rate in args.policy_rate:
            policy = rate if rate == THEIRS_SERVER else rate * machines
            bound = "envs" if envs <= policy else "policy"
            hours = total_steps / min(envs, policy) / 3600
            label = "one GPU server" if rate == THEIRS_SERVER else f"{rate:g}/s per machine"
            print(f"| {machines} x {args.cores} | {envs:,.0f} | {policy:,.0f} ({label}) | "
                  f"{bound} | {hours:.2f} |")
    if args.policy_ms:
        print(f"\nwithout a GPU: every core plays an env and runs its own policy, a call of "
              f"MS ms every {args.chunk} control steps")
        print("| machines x cores | policy ms a call | obs/s per core | hours |")
        print("|---|---:|---:|---:|")
        for machines in args.machines:
            for ms in args.policy_ms:
                core = 1.0 / (1.0 / per_worker + ms / 1000.0 / args.chunk)
                hours = total_steps / (machines * args.cores * core) / 3600
                print(f"| {machines} x {args.cores} | {ms:g} | {core:.2f} | {hours:.2f} |")


if __name__ == "__main__":
    main()
