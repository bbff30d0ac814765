"""The reactivity sweep is deterministic: the same sweep twice, and with 1 worker against 2,
gives identical rows in every column but the wall-clock ones.

    python benchmarks/sweep_determinism.py --episodes 4 --max-steps 400

Runs ``reactvla-bench sweep`` three times into three files (the scripted expert in chunks
of 8 on RoboIMI-PegSocket-v1; fixed latencies and a latency profile; the async and ensemble
executors) and compares the rows episode by episode: every column except the wall-clock
measurements (latencies, step times, wall time) and the provenance that names the run
(host, time).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

from stamp import stamp

from reactvla_bench.results import TIMING_COLUMNS, read_rows, resume_key

# the wall-clock measurements, and the provenance that names the run rather than the episode
VOLATILE = TIMING_COLUMNS | {"finished_at", "host", "git_commit", "package_version"}


def sweep(out: Path, workers: int, args: argparse.Namespace) -> list[dict[str, str]]:
    command = [sys.executable, "-m", "reactvla_bench", "sweep", "--policy", "scripted",
               "--policy-kwargs", "chunk=8", "--env", args.env, "--episodes",
               str(args.episodes), "--seed", "1000", "--max-steps", str(args.max_steps),
               "--workers", str(workers), "--latency-ms", "0,50,200", "--latency",
               "profile:p0=5,p50=40,p95=120,p100=200", "--executor", "async", "ensemble",
               "--out", str(out)]
    subprocess.run(command, check=True, capture_output=True)
    return read_rows(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="RoboIMI-PegSocket-v1")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--max-steps", type=int, default=400)
    args = parser.parse_args()
    print(stamp("sweep determinism", f"{args.env}, scripted (chunk 8), {args.episodes} "
                f"episodes, {args.max_steps} steps, latencies ms:0, ms:50, ms:200 and a "
                "profile; executors async, ensemble"))
    with tempfile.TemporaryDirectory() as folder:
        runs = {name: sweep(Path(folder) / f"{name}.csv", workers, args)
                for name, workers in (("first", 1), ("again", 1), ("two workers", 2))}
    keyed = {name: {resume_key(row): row for row in rows} for name, rows in runs.items()}
    first = keyed["first"]
    failures = 0
    for name in ("again", "two workers"):
        other = keyed[name]
        differing = [(key, column) for key, row in first.items() for column in row
                     if column not in VOLATILE and other.get(key, {}).get(column) != row[column]]
        failures += len(differing) + len(set(first) ^ set(other))
        print(f"{name}: {len(other)} rows, {len(set(first) ^ set(other))} unmatched, "
              f"{len(differing)} differing values"
              + (f" (first: {differing[0][1]})" if differing else ""))
    rewards = sorted({row["latency_model"] + " " + row["executor"] + ": " +
                      row["cumulative_reward"] for row in first.values()
                      if row["seed"] == "1000"})
    print("seed 1000's reward per point: " + "; ".join(rewards))
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
