"""Summary statistics of episode results: means, spreads, percentiles, intervals."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def percentiles_ms(latencies_s: Sequence[float], warmup: int) -> dict[str, float | None]:
    """Mean, p50, p95, p99 in ms, leaving out the first ``warmup`` calls when more remain."""
    values = np.asarray(latencies_s[warmup:] if len(latencies_s) > warmup else latencies_s)
    if values.size == 0:
        return {"mean": None, "p50": None, "p95": None, "p99": None}
    ms = values * 1000.0
    p50, p95, p99 = np.percentile(ms, [50, 95, 99])
    return {"mean": float(ms.mean()), "p50": float(p50), "p95": float(p95), "p99": float(p99)}


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
    """95% Wilson score interval of a success rate (Wilson, 1927); exact enough at n = 20."""
    if trials == 0:
        return (0.0, 0.0)
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return (max(0.0, centre - half), min(1.0, centre + half))


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    array = np.asarray(values, dtype=float)
    if array.size == 0:
        return (math.nan, math.nan)
    return (float(array.mean()), float(array.std(ddof=1)) if array.size > 1 else 0.0)
