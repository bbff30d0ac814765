"""``reactvla-bench collect``: record scripted-expert demonstrations to HDF5."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
from tqdm import tqdm

from .demos import DemoWriter, Episode
from .registry import make_expert_for


@dataclass
class CollectResult:
    kept: int
    attempted: int
    path: Path


def collect(env_id: str, episodes: int, out: str | Path, seed: int = 0,
            keep_failed: bool = False, max_attempts: int | None = None,
            env_kwargs: dict | None = None, progress: bool = True) -> CollectResult:
    """Record ``episodes`` expert episodes of ``env_id`` into ``out``.

    Seeds ``seed``, ``seed + 1``, ... are tried in order. Unless ``keep_failed``, only
    successful episodes are kept, and seeds are tried until ``episodes`` are kept or
    ``max_attempts`` (default ``2 * episodes``) seeds were used. Every camera, the state,
    the privileged env_state, actions and rewards are stored (layout: ``demos.py``).
    """
    env_kwargs = {"obs_mode": "all", **(env_kwargs or {})}
    env = gym.make(env_id, **env_kwargs)
    expert = make_expert_for(env_id)
    max_attempts = max_attempts or 2 * episodes
    attempted = 0
    bar = tqdm(total=episodes, desc=f"collect {env_id}", unit="demo", disable=not progress)
    try:
        with DemoWriter(out, env_id, env.unwrapped.instruction, env_kwargs,
                        env.unwrapped.control_hz) as writer:
            kept_before = writer.count
            while writer.count - kept_before < episodes and attempted < max_attempts:
                episode = Episode(seed=seed + attempted)
                obs, _ = env.reset(seed=episode.seed)
                expert.reset()
                done, info = False, {}
                while not done:
                    action = expert.act(obs)
                    next_obs, reward, terminated, truncated, info = env.step(action)
                    episode.add(obs, action, reward)
                    obs, done = next_obs, terminated or truncated
                episode.success = bool(info.get("is_success", False))
                attempted += 1
                if episode.success or keep_failed:
                    writer.write(episode)
                    bar.update(1)
                bar.set_postfix(tried=attempted, success=f"{bar.n}/{attempted}")
            kept = writer.count - kept_before
    finally:
        bar.close()
        env.close()
    return CollectResult(kept=kept, attempted=attempted, path=Path(out))
