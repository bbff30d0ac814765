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
    new: int = 0


def collect(env_id: str, episodes: int, out: str | Path, seed: int = 0,
            keep_failed: bool = False, max_attempts: int | None = None,
            env_kwargs: dict | None = None, progress: bool = True) -> CollectResult:
    """Record ``episodes`` expert episodes of ``env_id`` into ``out``.

    Seeds ``seed``, ``seed + 1``, ... are tried in order. Unless ``keep_failed``, only
    successful episodes are kept, and seeds are tried until ``episodes`` are kept or
    ``max_attempts`` (default ``2 * episodes``) seeds were used. Every camera, the state,
    the privileged env_state, actions and rewards are stored (layout: ``demos.py``).

    An ``out`` that already holds demos of the same env and settings is resumed, as ``run``
    resumes its CSV: a seed it holds counts as kept and is not played again, so collecting
    twice into one file never stores an episode twice (``kept`` counts them, ``new`` the
    ones this call recorded).
    """
    env_kwargs = {"obs_mode": "all", **(env_kwargs or {})}
    env = gym.make(env_id, **env_kwargs)
    expert = make_expert_for(env_id)
    max_attempts = max_attempts or 2 * episodes
    attempted = 0
    try:
        with DemoWriter(out, env_id, env.unwrapped.instruction, env_kwargs,
                        env.unwrapped.control_hz) as writer, \
                tqdm(total=episodes, desc=f"collect {env_id}", unit="demo",
                     disable=not progress) as bar:
            kept, held = 0, len(writer.seeds)
            while kept < episodes and attempted < max_attempts:
                episode = Episode(seed=seed + attempted)
                if episode.seed in writer.seeds:  # recorded by an earlier call
                    attempted += 1
                    kept += 1
                    bar.update(1)
                    continue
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
                    kept += 1
                    bar.update(1)
                bar.set_postfix(tried=attempted, success=f"{bar.n}/{attempted}")
            new = len(writer.seeds) - held
    finally:
        env.close()
    return CollectResult(kept=kept, attempted=attempted, path=Path(out), new=new)
