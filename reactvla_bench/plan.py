"""A run's plan: its episodes, made once by the env's suite, and the rows they become
(docs/architecture.md, "Data flow").

``plan_run`` asks the suite of ``config.env_id`` for its episodes (``Suite.plan``) and gives
each its resume key; ``make_row`` turns an episode and its outcome into a result row. The
worker pool, the resume logic, the recordings and the summary all take these ``Episode``
values; none recomputes a seed, a task or a key.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any

from .config import RunConfig
from .convergence import checkpoint_training
from .executors import EXECUTOR_VERSION
from .harness import EpisodeOutcome
from .motion import MOTION_METRICS
from .registry import suite_for
from .results import checkpoint_digest, format_value, provenance, resume_key
from .stats import percentiles_ms
from .suites import Episode, PlanSettings, Suite

EXECUTOR_STATS = ("infeasible_calls", "execute_horizon", "prefix_error_mean")


def settings_of(config: RunConfig) -> PlanSettings:
    return PlanSettings(env_id=config.env_id, episodes=config.episodes, seed=config.seed,
                        task_ids=config.task_ids, max_steps=config.max_steps,
                        env_kwargs=dict(config.env_kwargs), disturbance=config.disturbance)


def _json(value: dict[str, Any]) -> str:
    return json.dumps(value, sort_keys=True, default=str)


@dataclass(frozen=True)
class Plan:
    """The episodes of one run, in the order they are handed out, and what is common to
    all their rows."""

    config: RunConfig
    suite: Suite
    digest: str  # the checkpoint's (results.checkpoint_digest), hashed once
    episodes: tuple[Episode, ...]
    # how far the checkpoint trained (convergence.checkpoint_training), read once
    training: str = ""
    # --shared-policy: the server the players reach the run's policy at (url, token)
    policy_server: tuple[str, str] | None = None

    def settings_fields(self) -> dict[str, Any]:
        """The run's settings that, with an episode's own fields, identify its result."""
        config, timing = self.config, self.config.timing
        return {
            "env_id": config.env_id,
            "policy": config.policy,
            "checkpoint_digest": self.digest,
            "timing_mode": timing.mode,
            "latency_ms_fixed": timing.latency_ms if timing.simulated else None,
            "continue_chunk": timing.continue_chunk if timing.simulated else None,
            "executor": timing.executor,
            "latency_model": timing.latency,
            "executor_version": EXECUTOR_VERSION if timing.simulated else None,
            "policy_kwargs": _json(config.policy_kwargs),
            "max_steps": config.max_steps,
        }

    def identity(self, episode: Episode) -> dict[str, Any]:
        """Every column of RESUME_KEY (and the episode's index) for ``episode``."""
        return {**self.settings_fields(), "episode": episode.index,
                "env_kwargs": _json(episode.env_kwargs), **episode.fields()}


def plan_run(config: RunConfig) -> Plan:
    """The plan of ``config``: its suite's episodes, each with its resume key."""
    suite = suite_for(config.env_id)
    plan = Plan(config=config, suite=suite, digest=checkpoint_digest(config.checkpoint),
                episodes=(), training=checkpoint_training(config.checkpoint))
    episodes = []
    for episode in suite.plan(settings_of(config)):
        key = resume_key({name: format_value(value)
                          for name, value in plan.identity(episode).items()})
        episodes.append(dataclasses.replace(episode, key=key))
    return dataclasses.replace(plan, episodes=tuple(episodes))


def episode_fields(config: RunConfig, index: int) -> dict[str, Any]:
    """The identifying fields (seed, task, initial state, protocol) of episode ``index`` of
    the run's first task, by its suite's rule; for any index, planned or not."""
    suite = suite_for(config.env_id)
    settings = settings_of(config)
    return suite.episode(settings, suite.tasks(settings)[0], index).fields()


def make_row(plan: Plan, episode: Episode, outcome: EpisodeOutcome,
             policy_params: int | None, reference: bool | None = None) -> dict[str, Any]:
    """The result row of ``episode`` (results.COLUMNS); ``reference``: the policy's trait
    (None where the policy is not known, as for a crashed worker's row)."""
    config = plan.config
    warmup = config.timing.warmup_calls
    latency = percentiles_ms(outcome.latencies_s, warmup)
    server = percentiles_ms(outcome.server_s, warmup)
    queue = percentiles_ms(outcome.queue_s, warmup)
    # transport: end-to-end less the server's compute and (batching) its queue
    waits = outcome.queue_s or [0.0] * len(outcome.server_s)
    transport = percentiles_ms([total - inside - wait for total, inside, wait in
                                zip(outcome.latencies_s, outcome.server_s, waits, strict=False)],
                               warmup)
    sizes = outcome.batch_sizes[warmup:] if len(outcome.batch_sizes) > warmup \
        else outcome.batch_sizes
    steps = max(outcome.steps, 1)
    top = plan.suite.max_step_reward(config.env_id)
    normalised = (outcome.cumulative_reward / (episode.step_limit * top)
                  if top and episode.step_limit and not outcome.error else None)
    return {
        **plan.identity(episode),
        "checkpoint": config.checkpoint or "",
        "cumulative_reward": outcome.cumulative_reward,
        "max_reward": outcome.max_reward,
        "success": outcome.success,
        "success_at_end": outcome.success_at_end,
        "steps": outcome.steps,
        "steps_to_success": outcome.steps_to_success,
        "inference_calls": len(outcome.latencies_s),
        "latency_ms_mean": latency["mean"],
        "latency_ms_p50": latency["p50"],
        "latency_ms_p95": latency["p95"],
        "latency_ms_p99": latency["p99"],
        "env_step_ms_mean": 1000.0 * outcome.env_step_s / steps,
        "wall_s": outcome.wall_s,
        "error": outcome.error,
        "steps_during_inference": outcome.steps_during_inference,
        "amortized_latency_ms": 1000.0 * sum(outcome.latencies_s) / steps,
        "warmup_calls": config.timing.warmup_calls,
        "policy_params": policy_params,
        "reference": reference,
        "normalised_return": normalised,
        "steps_to_max_reward": outcome.steps_to_max_reward,
        "term_steps": json.dumps(outcome.term_steps, sort_keys=True) if outcome.term_steps
        else "",
        "server_ms_mean": server["mean"],
        "transport_ms_mean": transport["mean"],
        "queue_ms_mean": queue["mean"],
        "server_batch_mean": sum(sizes) / len(sizes) if sizes else None,
        "delay_mean": sum(outcome.delays) / len(outcome.delays) if outcome.delays else None,
        "delay_max": max(outcome.delays) if outcome.delays else None,
        "chunk_horizon": outcome.chunk_horizon,
        "disturbance_step": outcome.disturbance_step,
        "reaction_steps": outcome.reaction_steps,
        "reacted": None if outcome.reacted is None else int(outcome.reacted),
        **{name: outcome.executor_stats.get(name) for name in EXECUTOR_STATS},
        **{name: outcome.motion.get(name) for name in MOTION_METRICS},
        **provenance(config.device),
        "finished_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "training": plan.training,
    }
