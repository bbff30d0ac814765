"""Latency models: how many control steps pass while the policy computes a chunk, in
simulated timing (docs/architecture.md, "Latency and execution").

A model is given as a spec string (``--latency``), and every one but ``measured`` and
``scale`` is deterministic given the episode's seed, so a sweep over them gives the same
rows on any machine, with any number of workers:

- ``ms:50``: a fixed 50 ms per call;
- ``steps:2``: a fixed 2 control steps per call;
- ``measured``: the policy's own compute time, as the harness times it;
- ``scale:2``: twice the measured compute time ("what if my hardware were twice as slow");
- ``profile:p50=12,p95=20,p99=35``: a distribution given by percentiles (ms), drawn from a
  random stream seeded by the episode's seed;
- ``profile:FILE.csv`` (or ``profile:FILE.csv#policy=NAME`` to pick one policy's rows): the
  latency percentiles of an earlier results file, say a GPU run's, so that a CPU machine
  replays the GPU's latencies. Each episode draws one of the file's episodes (by the seed)
  and then every call's latency from that episode's percentiles.

A latency of L seconds at control period T costs ``ceil(L / T)`` steps (a chunk that is
ready at 20.0 ms of a 20 ms period is ready for the next step).

A profile's quantile function is the piecewise-linear curve through its (percentile,
value) points, flat beyond the first and the last; give ``p0`` and ``p100`` to bound it.
"""

from __future__ import annotations

import hashlib
import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SettingError

KINDS = ("ms", "steps", "measured", "scale", "profile")
# The profile columns of a results file, as (quantile, column).
PROFILE_COLUMNS = ((0.5, "latency_ms_p50"), (0.95, "latency_ms_p95"), (0.99, "latency_ms_p99"))
# Mixed into the episode seed, so the latency stream is not the policy's noise stream.
STREAM_SALT = 0x1A7E


def steps_for(latency_s: float, period_s: float) -> int:
    """Control steps that pass while a call of ``latency_s`` seconds computes."""
    if period_s <= 0.0:
        return 0
    return math.ceil(latency_s / period_s - 1e-9)


Knots = tuple[tuple[float, float], ...]  # (quantile in [0, 1], milliseconds), increasing


def quantile(knots: Knots, u: float) -> float:
    """The piecewise-linear quantile function through ``knots`` at ``u``."""
    qs = [q for q, _ in knots]
    values = [v for _, v in knots]
    return float(np.interp(u, qs, values))


def _knots(points: dict[float, float], where: str) -> Knots:
    if not points:
        raise SettingError("latency", f"{where} gives no percentiles")
    knots = tuple(sorted(points.items()))
    for q, value in knots:
        if not 0.0 <= q <= 1.0:
            raise SettingError("latency", f"{where}: percentile {100 * q:g} is not in 0..100")
        if not math.isfinite(value) or value < 0:
            raise SettingError("latency", f"{where}: latency {value} ms is not >= 0")
    if any(b[1] < a[1] for a, b in zip(knots, knots[1:], strict=False)):
        raise SettingError("latency", f"{where}: the percentiles must not decrease")
    return knots


def _inline_profile(text: str) -> Knots:
    points = {}
    for item in text.split(","):
        name, sep, value = item.strip().partition("=")
        if not sep or not name.startswith("p"):
            raise SettingError("latency", f"profile expects p50=12,p95=20 (ms), got {item!r}")
        try:
            points[float(name[1:]) / 100.0] = float(value)
        except ValueError:
            raise SettingError("latency", f"profile expects p50=12,p95=20 (ms), got "
                                          f"{item!r}") from None
    return _knots(points, "profile")


# Executors whose calls cost more than a plain call (a VJP per sampling step): a profile of
# plain calls does not charge them their own compute.
GUIDED_EXECUTORS = ("rtc", "hard", "bid")


def _file_profiles(text: str, executor: str | None = None) -> tuple[tuple[Knots, ...], str]:
    """The per-episode knots of a results file (with ``#column=value`` filters), and a
    label naming the file and a digest of the knots. Without an ``executor`` filter, a file
    that holds rows of the run's ``executor`` (by name) gives those; one that holds none
    gives its rows to any executor but the guided ones, which are refused: their calls
    cost more than the plain calls it recorded."""
    from .results import ResultsFileError, latest_rows, read_rows

    path, _, filters = text.partition("#")
    wanted = {}
    for item in filter(None, filters.split(",")):
        column, sep, value = item.partition("=")
        if not sep:
            raise SettingError("latency", f"profile filters are column=value, got {item!r}")
        wanted[column] = value
    if not Path(path).is_file():
        raise SettingError("latency", f"profile file {path!r} does not exist")
    try:
        rows = latest_rows(read_rows(path))
    except ResultsFileError as error:
        raise SettingError("latency", f"profile: {error}") from None
    rows = [row for row in rows if all(row.get(c) == v for c, v in wanted.items())
            and not row.get("error") and row.get("latency_ms_p50")]
    if executor is not None and "executor" not in wanted and rows:
        own = [row for row in rows if row.get("executor", "").partition(":")[0] == executor]
        if own:
            rows, filters = own, ",".join(filter(None, [filters, f"executor~{executor}"]))
        elif executor in GUIDED_EXECUTORS:
            raise SettingError("latency", f"profile file {path} has no rows of executor "
                                          f"{executor}, whose guided calls cost more than "
                                          f"the ones it recorded; give "
                                          f"profile:{path}#executor=NAME to replay another's")
    if not rows:
        raise SettingError("latency", f"profile file {path} has no rows with latencies"
                                      f"{' matching ' + filters if filters else ''}")
    policies = sorted({row["policy"] for row in rows})
    if len(policies) > 1:
        raise SettingError("latency", f"profile file {path} holds several policies "
                                      f"({', '.join(policies)}); pick one: "
                                      f"profile:{path}#policy={policies[0]}")
    profiles = tuple(_knots({q: float(row[column]) for q, column in PROFILE_COLUMNS
                             if row.get(column)}, f"profile {path}") for row in rows)
    digest = hashlib.sha256(repr(profiles).encode()).hexdigest()[:8]
    label = f"{Path(path).name}{'#' + filters if filters else ''}@{digest}"
    return profiles, label


@dataclass(frozen=True)
class LatencyModel:
    """A parsed latency spec. ``spec`` is its canonical form, written in the results."""

    kind: str
    value: float = 0.0  # ms, steps or the scale factor
    profiles: tuple[Knots, ...] = ()
    spec: str = ""

    @property
    def deterministic(self) -> bool:
        """Whether the delays depend on the episode's seed alone (not on the machine)."""
        return self.kind not in ("measured", "scale")

    @property
    def fixed_ms(self) -> float | None:
        return self.value if self.kind == "ms" else None

    def episode(self, seed: int | None, period_s: float) -> EpisodeLatency:
        """The delays of one episode played at control period ``period_s``."""
        return EpisodeLatency(self, seed or 0, period_s)


class EpisodeLatency:
    """One episode's delays: ``predict()`` says the next call's delay where it is known
    before the call (every model but measured and scale), ``delay(measured_s)`` gives it,
    ``estimate()`` is what a deployment can know of it: the maximum of the last ``window``
    delays (RTC's Algorithm 1, arXiv 2506.07339, keeps such a queue; ``initial``, its
    d_init, before the first call)."""

    def __init__(self, model: LatencyModel, seed: int, period_s: float, window: int = 10,
                 initial: int = 0):
        self.model, self.period = model, period_s
        self._recent: deque[int] = deque(maxlen=window)
        self._initial = initial
        self._next: int | None = None
        self._knots: Knots = ()
        if model.kind == "profile":
            self._rng = np.random.default_rng([seed, STREAM_SALT])
            choice = int(self._rng.integers(len(model.profiles)))
            self._knots = model.profiles[choice]
        self.last = 0  # the previous call's delay
        # a fixed model's delay, drawn once: every call's (the loop asks at every call)
        self._fixed = self._draw() if model.kind in ("ms", "steps") else None

    def _draw(self) -> int:
        kind = self.model.kind
        if kind == "ms":
            return steps_for(self.model.value / 1000.0, self.period)
        if kind == "steps":
            return int(self.model.value)
        return steps_for(quantile(self._knots, float(self._rng.random())) / 1000.0,
                         self.period)

    def predict(self) -> int | None:
        if self._fixed is not None:
            return self._fixed
        if not self.model.deterministic:
            return None
        if self._next is None:
            self._next = self._draw()
        return self._next

    def expected(self) -> int:
        """The next call's delay if known, else the previous call's (what a deployment
        that plans ahead, as asynchronous inference does, would assume)."""
        predicted = self.predict()
        return self.last if predicted is None else predicted

    def delay(self, measured_s: float) -> int:
        kind = self.model.kind
        if kind == "measured":
            steps = steps_for(measured_s, self.period)
        elif kind == "scale":
            steps = steps_for(measured_s * self.model.value, self.period)
        else:
            steps = self.predict()
            self._next = None
        self.last = steps
        self._recent.append(steps)
        return steps

    def estimate(self) -> int:
        """The next call's delay as the executor plans with it: the maximum of the recent
        ones (exact from the second call on under a fixed model)."""
        if self._fixed is not None and self._recent:
            return self._fixed  # every delay so far was the fixed one
        return max(self._recent) if self._recent else self._initial


def _number(text: str, what: str, whole: bool = False) -> float:
    try:
        value = float(text)
    except ValueError:
        raise SettingError("latency", f"{what} must be a number, got {text!r}") from None
    if not math.isfinite(value) or value < 0 or (whole and value != int(value)):
        kind = "a whole number" if whole else "a finite number"
        raise SettingError("latency", f"{what} must be {kind} >= 0, got {text}")
    return value


def parse_latency(spec: str, executor: str | None = None) -> LatencyModel:
    """The model of a ``--latency`` spec (see the module's docstring) for a run of
    ``executor`` (its name: a profile file's rows of that executor are replayed where it
    has some); SettingError, one line, for one it cannot be."""
    kind, sep, argument = spec.strip().partition(":")
    if kind not in KINDS:
        raise SettingError("latency", "must be ms:N, steps:N, measured, scale:K or "
                                      f"profile:... , got {spec!r}")
    if kind == "measured":
        if sep:
            raise SettingError("latency", "measured takes no argument")
        return LatencyModel("measured", spec="measured")
    if not argument:
        example = {"ms": "50", "steps": "2", "scale": "2"}.get(kind, "p50=12,p95=20")
        raise SettingError("latency", f"{kind} needs a value, e.g. {kind}:{example}")
    if kind == "ms":
        value = _number(argument, "ms")
        return LatencyModel("ms", value, spec=f"ms:{value:g}")
    if kind == "steps":
        value = _number(argument, "steps", whole=True)
        return LatencyModel("steps", value, spec=f"steps:{int(value)}")
    if kind == "scale":
        value = _number(argument, "scale")
        return LatencyModel("scale", value, spec=f"scale:{value:g}")
    if "=" in argument.partition("#")[0]:
        knots = _inline_profile(argument)
        text = ",".join(f"p{100 * q:g}={v:g}" for q, v in knots)
        return LatencyModel("profile", profiles=(knots,), spec=f"profile:{text}")
    profiles, label = _file_profiles(argument, executor)
    return LatencyModel("profile", profiles=profiles, spec=f"profile:{label}")
