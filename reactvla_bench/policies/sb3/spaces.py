"""Our nested observation dicts, flattened to the one level Stable-Baselines3 accepts.

SB3's ``MultiInputPolicy`` takes a ``Dict`` of arrays but no ``Dict`` inside it (its
``check_env`` warns, its policies fail), so ``{"images": {"top": ...}, "state": ...}``
becomes ``{"images.top": ..., "state": ...}`` for training and acting alike.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

SEPARATOR = "."


def is_nested(space: gym.Space) -> bool:
    return isinstance(space, gym.spaces.Dict) and any(
        isinstance(sub, gym.spaces.Dict) for sub in space.spaces.values())


def flat_space(space: gym.spaces.Dict, prefix: str = "") -> gym.spaces.Dict:
    fields: dict[str, gym.Space] = {}
    for key, sub in space.spaces.items():
        if isinstance(sub, gym.spaces.Dict):
            fields.update(flat_space(sub, f"{prefix}{key}{SEPARATOR}").spaces)
        else:
            fields[f"{prefix}{key}"] = sub
    return gym.spaces.Dict(fields)


def flat_obs(obs: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    fields: dict[str, Any] = {}
    for key, value in obs.items():
        if isinstance(value, dict):
            fields.update(flat_obs(value, f"{prefix}{key}{SEPARATOR}"))
        else:
            fields[f"{prefix}{key}"] = value
    return fields


class FlattenDict(gym.ObservationWrapper):
    """A nested ``Dict`` observation as one level of keys joined by dots."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = flat_space(env.observation_space)

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        return flat_obs(observation)


def schema_keys(space: gym.Space) -> tuple[str, ...]:
    """The top-level observation keys of our schema that a (flattened) space reads."""
    if not isinstance(space, gym.spaces.Dict):
        return ()
    return tuple(sorted({key.split(SEPARATOR)[0] for key in space.spaces}))
