"""Paired differences between two executors of a reactivity sweep: does one beat the other?

    python benchmarks/executor_difference.py leaderboards/reactivity_learned.csv \\
        --executors rtc async

The points of a sweep share their seeds, so at each latency the comparison is paired: the
per-seed difference of the scores (B's minus A's; the normalised return in %, or success)
with its mean and 95 % Student t interval. A difference whose interval excludes 0 is one
the episodes can tell apart.
"""

from __future__ import annotations

import argparse

from stamp import stamp

from reactvla_bench.reactivity import curves
from reactvla_bench.results import latest_rows, read_rows
from reactvla_bench.stats import mean_interval


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+")
    parser.add_argument("--executors", nargs=2, default=["rtc", "async"], metavar=("B", "A"))
    args = parser.parse_args()
    rows = [row for path in args.results for row in latest_rows(read_rows(path))]
    found, _ = curves(rows)
    b, a = args.executors
    print(stamp(f"paired differences, {b} minus {a}", ", ".join(args.results)))
    print("| env | method | latency | n | difference | 95% interval |")
    print("|---|---|---:|---:|---:|---|")
    pairs = 0
    for curve_b in found:
        if curve_b.executor != b:
            continue
        for curve_a in found:
            if (curve_a.executor, curve_a.env_id, curve_a.method, curve_a.unit) != (
                    a, curve_b.env_id, curve_b.method, curve_b.unit):
                continue
            scale = 100.0 if curve_b.success else 1.0
            points_a = {p.latency: p.values for p in curve_a.points}
            for point in curve_b.points:
                other = points_a.get(point.latency)
                if other is None:
                    continue
                seeds = sorted(set(point.values) & set(other))
                diffs = [scale * (point.values[s] - other[s]) for s in seeds]
                interval = mean_interval(diffs)
                if interval is None:
                    continue
                mean, low, high = interval
                pairs += 1
                unit = "ms" if curve_b.unit == "ms" else "steps"
                print(f"| {curve_b.env_id} | {curve_b.method} | {point.latency:g} {unit} | "
                      f"{len(diffs)} | {mean:+.1f} | [{low:+.1f}, {high:+.1f}] |")
    if not pairs:
        print(f"no method has both {b} and {a} points")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
