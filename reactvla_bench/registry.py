"""Registration of the benchmark's environments with Gymnasium."""

from __future__ import annotations

import gymnasium as gym

ROBOIMI_ENTRY_POINT = "reactvla_bench.envs.roboimi.env:RoboIMIEnv"
ROBOIMI_HORIZON = 1000  # 20 s at 50 Hz (the task issue); override with max_episode_steps=

# id -> keyword arguments of RoboIMIEnv
ROBOIMI_ENVS = {
    "RoboIMI-PegSocket-v0": {"task": "peg_socket"},
    "RoboIMI-Transfer-v0": {"task": "transfer"},
}


def register_envs() -> None:
    """Register every environment id; safe to call more than once."""
    for env_id, kwargs in ROBOIMI_ENVS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point=ROBOIMI_ENTRY_POINT,
            kwargs=kwargs,
            max_episode_steps=ROBOIMI_HORIZON,
        )


def env_ids() -> list[str]:
    """The environment ids this package registers."""
    return list(ROBOIMI_ENVS)


def make_expert_for(env_id: str):
    """The scripted expert of a registered environment (RoboIMI tasks have one)."""
    spec = gym.spec(env_id)
    if spec.entry_point != ROBOIMI_ENTRY_POINT:
        raise ValueError(f"environment {env_id!r} has no scripted expert")
    from .envs.roboimi.experts import make_expert

    return make_expert(spec.kwargs["task"])
