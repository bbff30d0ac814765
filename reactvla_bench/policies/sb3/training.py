"""``reactvla-bench train --policy sb3 --policy-kwargs algo=SAC --env ID --steps N --out DIR``.

Trains with Stable-Baselines3 on ``n_envs`` copies of the env (a vectorized env), with
``HerReplayBuffer`` where the env is goal-conditioned (a ``Dict`` with ``observation``,
``achieved_goal`` and ``desired_goal`` and a ``compute_reward``) and the algorithm learns
off-policy. Writes ``DIR/agent.zip`` (SB3's own format, so SB3 loads it as it is) and
``DIR/train.json``, what was trained and how.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ...serving.wire import space_to_wire
from .policy import MODEL_FILE, OFF_POLICY, algorithm_class
from .spaces import FlattenDict, is_nested

GOAL_KEYS = {"observation", "achieved_goal", "desired_goal"}
# SAC + HER on the Fetch tasks: rl-baselines3-zoo, hyperparams/her.yml (FetchReach), less
# its observation normalisation and time-feature wrapper.
SAC_HER_DEFAULTS = {"gamma": 0.95, "learning_rate": 1e-3, "batch_size": 256,
                    "learning_starts": 1000, "policy_kwargs": {"net_arch": [64, 64]}}
HER_DEFAULTS = {"n_sampled_goal": 4, "goal_selection_strategy": "future"}


@dataclass
class SB3Result:
    steps: int
    checkpoint: str
    seconds: float


def is_goal_conditioned(env: gym.Env) -> bool:
    space = env.observation_space
    return (isinstance(space, gym.spaces.Dict) and GOAL_KEYS <= set(space.spaces)
            and callable(getattr(env.unwrapped, "compute_reward", None)))


def _plain(value: Any) -> Any:
    """JSON for what json cannot write: arrays as lists, anything else as text."""
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    return str(value)


def policy_network(space: gym.Space) -> str:
    if isinstance(space, gym.spaces.Dict):
        return "MultiInputPolicy"
    if isinstance(space, gym.spaces.Box) and len(space.shape) == 3:
        return "CnnPolicy"
    return "MlpPolicy"


def make_training_env(env_id: str, env_kwargs: dict[str, Any]) -> gym.Env:
    from ...registry import ensure_registered, is_schema_env

    ensure_registered(env_id)
    kwargs = dict(env_kwargs)
    if is_schema_env(env_id):
        kwargs.setdefault("obs_mode", "state")  # the privileged state: what RL learns from
    env = gym.make(env_id, **kwargs)
    return FlattenDict(env) if is_nested(env.observation_space) else env


def train(env_id: str, out: str, steps: int, algo: str = "SAC", n_envs: int = 2,
          seed: int = 0, device: str = "cpu", env_kwargs: dict[str, Any] | None = None,
          **algo_kwargs: Any) -> SB3Result:
    from stable_baselines3 import HerReplayBuffer
    from stable_baselines3.common.env_util import make_vec_env

    if n_envs < 1:
        raise ValueError(f"n_envs must be at least 1, got {n_envs}")
    name = algo.lower()
    algorithm = algorithm_class(name)
    env_kwargs = dict(env_kwargs or {})
    probe = make_training_env(env_id, env_kwargs)
    goal = is_goal_conditioned(probe)
    network = policy_network(probe.observation_space)
    probe.close()
    vec_env = make_vec_env(lambda: make_training_env(env_id, env_kwargs), n_envs=n_envs,
                           seed=seed)
    kwargs: dict[str, Any] = {}
    if goal and name in OFF_POLICY:
        kwargs.update(replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=HER_DEFAULTS)
        if name == "sac":
            kwargs.update(SAC_HER_DEFAULTS)
    if name in OFF_POLICY and n_envs > 1:
        kwargs["gradient_steps"] = -1  # one gradient step per env step, as with one env
    kwargs.update(algo_kwargs)
    model = algorithm(network, vec_env, seed=seed, device=device, verbose=0, **kwargs)
    started = time.perf_counter()
    model.learn(total_timesteps=steps)
    seconds = time.perf_counter() - started
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    model.save(str(folder / MODEL_FILE))
    vec_env.close()
    record = {"env_id": env_id, "algo": name, "steps": steps, "n_envs": n_envs, "seed": seed,
              "her": "replay_buffer_class" in kwargs, "network": network,
              "env_kwargs": env_kwargs, "seconds": round(seconds, 1),
              "algo_kwargs": {key: value for key, value in kwargs.items()
                              if key != "replay_buffer_class"},
              # the spaces in a form that loads without unpickling (policy.safe_objects)
              "observation_space": space_to_wire(model.observation_space),
              "action_space": space_to_wire(model.action_space)}
    (folder / "train.json").write_text(json.dumps(record, indent=2, default=_plain) + "\n")
    return SB3Result(steps=steps, checkpoint=str(folder / MODEL_FILE), seconds=seconds)
