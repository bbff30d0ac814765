"""Aggregates of result rows per (env, policy, checkpoint): what a run prints at the end and
what the leaderboards tabulate."""

from __future__ import annotations

import json
import math
import re
import statistics
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from .stats import mean_std, wilson_interval


def _floats(rows: Iterable[Mapping[str, str]], column: str) -> list[float]:
    return [float(row[column]) for row in rows if row.get(column, "") not in ("", None)]


def latency_label(spec: str) -> str:
    """A latency model's spec in words: ``ms:100`` -> ``100 ms``, ``steps:2`` -> ``2 steps``."""
    kind, _, value = spec.partition(":")
    if kind == "ms":
        return f"{value} ms"
    if kind == "steps":
        return f"{value} step{'s' if value != '1' else ''}"
    if kind == "scale":
        return f"measured latency x{value}"
    return {"measured": "measured latency", "": "measured latency"}.get(kind, spec)


def timing_label(row: Mapping[str, str]) -> str:
    """'' for the usual synchronous evaluation, else the executor and the simulated
    latency: ``simulated 100 ms, hold``."""
    executor = row.get("executor") or ""
    if (row.get("timing_mode") or "sync") == "sync" and executor in ("", "sync"):
        return ""
    return f"simulated {latency_label(row.get('latency_model') or '')}, {executor or 'hold'}"


def kwargs_label(row: Mapping[str, str]) -> str:
    """A row's policy overrides as ``k=v, k=v`` ('' for none): a checkpoint sampled two
    ways is two methods."""
    try:
        kwargs = json.loads(row.get("policy_kwargs") or "{}")
    except json.JSONDecodeError:
        return str(row.get("policy_kwargs"))
    return ", ".join(f"{key}={value}" for key, value in kwargs.items())


def env_label(row: Mapping[str, str]) -> str:
    """A row's gym.make arguments, but the task (tasks of one env pool into one entry)."""
    try:
        kwargs = json.loads(row.get("env_kwargs") or "{}")
    except json.JSONDecodeError:
        return str(row.get("env_kwargs"))
    if not isinstance(kwargs, dict):
        return str(kwargs)
    return ", ".join(f"{key}={value}" for key, value in kwargs.items() if key != "task_id")


def disturbance_label(row: Mapping[str, str]) -> str:
    """The kind of a row's planned disturbance (``jump``, ``displace``...), '' for none: the
    realisations differ by seed, the kind is the setting."""
    try:
        planned = json.loads(row.get("disturbance") or "null")
    except json.JSONDecodeError:
        return "unreadable"
    return str(planned.get("kind", "")) if isinstance(planned, dict) else ""


# The built-in reference policies, for rows written before the ``reference`` column existed.
BUILTIN_REFERENCES = frozenset({"hold", "random", "scripted", "replay"})


def is_reference(policy: str, rows: Iterable[Mapping[str, str]]) -> bool:
    """Whether a policy's rows come from a reference point rather than a method: the rows'
    ``reference`` column (the policy's trait), or, in files older than it, the name of a
    built-in reference."""
    marks = [row.get("reference") or "" for row in rows]
    if any(marks):
        return "1" in marks
    return policy in BUILTIN_REFERENCES


def _median(rows: Iterable[Mapping[str, str]], column: str) -> float | None:
    values = _floats(rows, column)
    return statistics.median(values) if values else None


def measured_calls(row: Mapping[str, str]) -> int:
    """Calls behind a row's latency statistics: all but the warm-up ones, when more remain
    (``stats.percentiles_ms``)."""
    calls, warmup = int(row["inference_calls"]), int(row["warmup_calls"] or 0)
    return calls - warmup if calls > warmup else calls


def run_of(path: str) -> tuple[Path, str]:
    """(run folder, snapshot name) of a checkpoint: a training snapshot RUN/snapshots/step_N
    is (RUN, "step_N"); any other checkpoint is its own run, ("" for the snapshot)."""
    folder = Path(path)
    if folder.parent.name == "snapshots" and folder.name.startswith("step_"):
        return folder.parent.parent, folder.name
    return folder, ""


def checkpoint_label(path: str) -> str:
    """A checkpoint's folder name; a training snapshot (RUN/snapshots/step_N) is RUN@step_N."""
    run, step = run_of(path)
    return f"{run.name}@{step}" if step else run.name


@dataclass
class Aggregate:
    env_id: str
    policy: str
    checkpoint: str
    timing: str  # "" for sync, else e.g. "simulated 100 ms, hold"
    kwargs: str  # the policy overrides, e.g. "sampler=ddim, inference_steps=10"
    protocol: str  # the suite's evaluation protocol, where it has several; "" elsewhere
    max_steps: str  # the step limit the run chose ("" for the env's own)
    env_settings: str  # gym.make arguments of the run, e.g. "obs_mode=state" ("" for none)
    checkpoint_digest: str
    episodes: int
    errors: int
    reward_mean: float
    reward_std: float
    successes: int
    success_ci: tuple[float, float]
    successes_at_end: int | None  # None for rows written before the column existed
    latency_ms_mean: float | None  # pooled over every measured call
    latency_ms_p50: float | None  # median over episodes of each episode's percentile
    latency_ms_p95: float | None
    latency_ms_p99: float | None
    steps_per_s: float | None
    wall_s: float
    policy_params: int | None
    rewards: tuple[float, ...] = ()  # each episode's cumulative reward
    episode_latency_ms: tuple[float, ...] = ()  # each episode's mean latency
    reference: bool = False  # a reference point (hold, random...), not a method
    seeds: tuple[int, ...] = ()  # each episode's seed, in the order of ``rewards``
    normalised: tuple[float, ...] = ()  # each episode's R / (T r_max), where recorded
    vs_expert: float | None = None  # the return relative to the scripted expert's, same seeds
    # (best per-step reward, the first step it came) of each episode that records both
    best_steps: tuple[tuple[float, int], ...] = ()
    term_steps: dict[str, float] = field(default_factory=dict)  # mean steps per term
    disturbance: str = ""  # the kind of the episodes' planned disturbance ('' for none)
    distinction: str = ""  # set by aggregate() where the label alone would be ambiguous
    seeds_pooled: int = 0  # with pool_seeds: how many checkpoints (training seeds) pooled
    training: str = ""  # how far its checkpoint trained (summary.training_label)

    @property
    def method(self) -> str:
        """Policy, with its checkpoint's file name, overrides and timing when they are set."""
        label = self.policy
        details = []
        if self.seeds_pooled:  # the checkpoint is the run family
            plural = "s" if self.seeds_pooled > 1 else ""
            details.append(f"{Path(self.checkpoint).name}, {self.seeds_pooled} seed{plural}")
        elif self.checkpoint:
            details.append(checkpoint_label(self.checkpoint))
        details += [self.kwargs] if self.kwargs else []
        if details:
            label += f" ({'; '.join(details)})"
        label += self.distinction
        if self.timing:
            label += f" [{self.timing}]"
        if self.protocol:
            label += f" [{self.protocol} protocol]"
        return label

    @property
    def success_rate(self) -> float:
        return self.successes / self.episodes if self.episodes else math.nan

    @property
    def success_at_end_rate(self) -> float | None:
        if self.successes_at_end is None or not self.episodes:
            return None
        return self.successes_at_end / self.episodes


def seed_pool(checkpoint: str) -> str:
    """The training run family of a checkpoint: its run folder (a snapshot's RUN of
    RUN/snapshots/step_N) with a trailing training-seed suffix ``-sN`` taken off."""
    if not checkpoint:
        return ""
    run, _ = run_of(checkpoint)
    return str(run.parent / re.sub(r"-s\d+$", "", run.name))


def aggregate_key(row: Mapping[str, str], pool_seeds: bool = False) -> tuple[str, ...]:
    """The settings that make ``row`` one entry of ``aggregate``: env, policy, checkpoint
    (with ``pool_seeds``, its run family), overrides, timing, protocol, step limit, env
    arguments, digest, the kind of disturbance."""
    checkpoint = row["checkpoint"]
    digest = row.get("checkpoint_digest") or ""
    if pool_seeds and checkpoint:
        checkpoint, digest = seed_pool(checkpoint), ""
    return (row["env_id"], row["policy"], checkpoint, kwargs_label(row), timing_label(row),
            row.get("protocol") or "", row.get("max_steps") or "", env_label(row), digest,
            disturbance_label(row))


def aggregate(rows: list[Mapping[str, str]], pool_seeds: bool = False) -> list[Aggregate]:
    """One aggregate per setting that changes results (env, policy, checkpoint and its
    digest, policy overrides, env arguments, step limit, timing, protocol, the kind of
    disturbance), in first-seen
    order; the tasks of an env of several tasks pool into one. With ``pool_seeds``, the
    checkpoints of one training run family (``seed_pool``: ``ck/reactvla-state-s0``,
    ``-s1``, ... and their snapshots) pool into one entry, labelled with the family and
    its number of seeds."""
    groups: dict[tuple[str, ...], list[Mapping[str, str]]] = {}
    for row in rows:
        groups.setdefault(aggregate_key(row, pool_seeds), []).append(row)
    result = []
    for (env_id, policy, checkpoint, kwargs, timing, protocol, max_steps, env_settings,
         digest, disturbance), members in groups.items():
        rewards = _floats(members, "cumulative_reward")
        successes = sum(int(row["success"]) for row in members)
        at_end = [int(row["success_at_end"]) for row in members if row.get("success_at_end")]
        calls = [measured_calls(row) for row in members if row.get("latency_ms_mean")]
        means = _floats(members, "latency_ms_mean")
        pooled = (sum(c * m for c, m in zip(calls, means, strict=True)) / sum(calls)
                  if calls and sum(calls) else None)

        steps = sum(int(row["steps"]) for row in members)
        wall = sum(_floats(members, "wall_s"))
        params = _floats(members, "policy_params")
        mean, std = mean_std(rewards)
        result.append(Aggregate(
            env_id=env_id, policy=policy, checkpoint=checkpoint, kwargs=kwargs, timing=timing,
            protocol=protocol, max_steps=max_steps, env_settings=env_settings,
            checkpoint_digest=digest, disturbance=disturbance, episodes=len(members),
            errors=sum(1 for row in members if row.get("error")),
            reward_mean=mean, reward_std=std, successes=successes,
            success_ci=wilson_interval(successes, len(members)),
            successes_at_end=sum(at_end) if len(at_end) == len(members) else None,
            latency_ms_mean=pooled, latency_ms_p50=_median(members, "latency_ms_p50"),
            latency_ms_p95=_median(members, "latency_ms_p95"),
            latency_ms_p99=_median(members, "latency_ms_p99"),
            steps_per_s=steps / wall if wall > 0 else None, wall_s=wall,
            policy_params=int(params[0]) if params else None,
            rewards=tuple(rewards), episode_latency_ms=tuple(means),
            reference=is_reference(policy, members),
            seeds=tuple(int(row["seed"]) for row in members if row.get("cumulative_reward")),
            normalised=tuple(_floats(members, "normalised_return")),
            best_steps=tuple((float(row["max_reward"]), int(row["steps_to_max_reward"]))
                             for row in members
                             if row.get("max_reward") and row.get("steps_to_max_reward")),
            term_steps=_mean_terms(members),
            seeds_pooled=len({row["checkpoint"] for row in members})
            if pool_seeds and checkpoint else 0,
            training=training_label(members),
        ))
    _distinguish(result)
    _relate_to_expert(result)
    return result


def training_label(rows: list[Mapping[str, str]]) -> str:
    """How far the rows' checkpoint trained (the results' ``training``), as its newest row
    says (a run trained further relabels its snapshots). Where the rows hold several
    checkpoints (pooled training seeds, or the tasks of a comparison), each one's, named
    by its file name (and env, where there are several), "no training record" for one
    whose rows have none; "" where no row has one."""
    newest: dict[tuple[str, str], str] = {}
    for row in rows:
        key = (row.get("env_id", ""), row.get("checkpoint", ""))
        if row.get("training"):
            newest[key] = row["training"]
        else:
            newest.setdefault(key, "")
    if not any(newest.values()):
        return ""
    if len(newest) == 1:
        return next(iter(newest.values()))
    several = len({env for env, _ in newest}) > 1
    return "; ".join(f"{checkpoint_label(path) if path else 'no checkpoint'}"
                     + (f" on {env}" if several else "")
                     + f": {text or 'no training record'}"
                     for (env, path), text in newest.items())


def _mean_terms(rows: list[Mapping[str, str]]) -> dict[str, float]:
    """Mean steps per episode that each reward term (or stage) was on, over the rows that
    record ``term_steps`` (an episode without a term counts 0 for it)."""
    counts = []
    for row in rows:
        try:
            counts.append(json.loads(row.get("term_steps") or "null"))
        except json.JSONDecodeError:
            continue
    counts = [c for c in counts if isinstance(c, dict)]
    names = sorted({name for c in counts for name in c})
    return {name: sum(float(c.get(name, 0)) for c in counts) / len(counts) for name in names}


EXPERT = "scripted"  # the reference a return is related to


def _relate_to_expert(aggregates: list[Aggregate]) -> None:
    """Each entry's return relative to the scripted expert's on the same env, settings and
    seeds: sum of its returns / sum of the expert's, over the seeds both played."""
    experts = {(a.env_id, a.max_steps, a.env_settings, a.protocol): a for a in aggregates
               if a.policy == EXPERT and not a.kwargs and not a.timing}
    for agg in aggregates:
        expert = experts.get((agg.env_id, agg.max_steps, agg.env_settings, agg.protocol))
        if expert is None:
            continue
        theirs = dict(zip(expert.seeds, expert.rewards, strict=True))
        common = [(reward, theirs[seed]) for seed, reward in zip(agg.seeds, agg.rewards,
                                                                 strict=True) if seed in theirs]
        denominator = sum(theirs_reward for _, theirs_reward in common)
        if common and denominator > 0:
            agg.vs_expert = sum(reward for reward, _ in common) / denominator


def _distinguish(aggregates: list[Aggregate]) -> None:
    """Entries of one env whose labels would be the same (same policy, checkpoint name,
    overrides, timing, protocol) but whose other settings differ get those settings added
    to their labels: the step limit, the env's arguments, the checkpoint's digest, the kind
    of disturbance."""
    by_label: dict[tuple[str, str], list[Aggregate]] = {}
    for agg in aggregates:
        by_label.setdefault((agg.env_id, agg.method), []).append(agg)
    for group in by_label.values():
        if len(group) < 2:
            continue
        for name, show in (("max_steps", lambda v: f" [{v or 'full'} steps]"),
                           ("env_settings", lambda v: f" {{{v or 'defaults'}}}"),
                           ("checkpoint_digest", lambda v: f" #{v[:6] or 'none'}"),
                           ("disturbance", lambda v: f" [{v or 'no'} disturbance]")):
            if len({getattr(agg, name) for agg in group}) > 1:
                for agg in group:
                    agg.distinction += show(getattr(agg, name))


# C0 and C1 control characters (an escape sequence that recolours or clears a terminal)
_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f]")


def printable(text: str) -> str:
    """``text`` on one line, with no control character: a line break or tab as a space,
    any other as U+FFFD, so a name or message from a results file or a policy printed to
    a terminal cannot move its cursor, clear it or retitle it."""
    return _CONTROL.sub(lambda m: " " if m.group() in "\t\n\v\f\r" else "\ufffd", text)


def _ms(value: float | None) -> str:
    return "--" if value is None else f"{value:.2f}"


def summary_table(aggregates: list[Aggregate]) -> str:
    """A fixed-width text table for the terminal."""
    header = ["env", "policy", "episodes", "reward mean±std", "success [95% CI]",
              "latency p50/p95/p99 ms", "steps/s", "episode s (sum)", "errors"]
    lines = [header]
    for agg in aggregates:
        low, high = agg.success_ci
        lines.append([
            agg.env_id, agg.method,
            str(agg.episodes), (f"{agg.reward_mean:.1f} ± {agg.reward_std:.1f}"
                                if agg.episodes > 1 else f"{agg.reward_mean:.1f}"),
            f"{agg.success_rate:.0%} [{low:.0%}, {high:.0%}]",
            f"{_ms(agg.latency_ms_p50)}/{_ms(agg.latency_ms_p95)}/{_ms(agg.latency_ms_p99)}",
            "--" if agg.steps_per_s is None else f"{agg.steps_per_s:.0f}",
            f"{agg.wall_s:.1f}", str(agg.errors),
        ])
    lines = [[printable(cell) for cell in line] for line in lines]
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    return "\n".join("  ".join(cell.ljust(width) for cell, width in zip(line, widths,
                                                                         strict=True))
                     for line in lines)
