"""Demonstrations as HDF5 in the robomimic layout that LIBERO's released datasets use.

::

    data/                      attrs: env_id, instruction, env_kwargs (JSON), control_hz, total
      demo_<i>/                attrs: num_samples, seed, success, cumulative_reward
        obs/<camera>           uint8 (T, H, W, 3), one per camera
        obs/state              float32 (T, 16)
        obs/env_state          float32 (T, 7 n)
        actions                float32 (T, action_dim)
        rewards                float32 (T,)
        dones                  uint8 (T,), 1 at the last step

``obs[t]`` is the observation the action ``actions[t]`` was chosen from (robomimic's
convention), so a policy trained on ``(obs[t], actions[t:t+K])`` reads our demos and
LIBERO's alike.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np


@dataclass
class Episode:
    """One episode's steps, gathered in memory until it is written."""

    seed: int
    observations: list[dict[str, Any]] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    success: bool = False

    def add(self, obs: dict[str, Any], action: np.ndarray, reward: float) -> None:
        self.observations.append(obs)
        self.actions.append(np.asarray(action, dtype=np.float32))
        self.rewards.append(float(reward))

    def flat_observations(self) -> dict[str, np.ndarray]:
        """Observation arrays stacked over time, images flattened to their camera name."""
        keys: dict[str, list] = {}
        for obs in self.observations:
            for key, value in obs.items():
                if key == "images":
                    for camera, image in value.items():
                        keys.setdefault(camera, []).append(image)
                else:
                    keys.setdefault(key, []).append(value)
        return {key: np.stack(values) for key, values in keys.items()}


class DemoFileMismatch(ValueError):
    """The file already holds demonstrations of another env or other env settings."""


class DemoWriter:
    """Appends episodes to an HDF5 file, flushing after each so none that finished is lost.

    A file that already holds demonstrations is resumed: ``seeds`` says which seeds it holds,
    so that a collection run again skips them instead of storing them twice. A file recorded
    from another env id or other env settings is refused (``DemoFileMismatch``) before
    anything is written to it."""

    def __init__(self, path: str | Path, env_id: str, instruction: str,
                 env_kwargs: dict[str, Any], control_hz: float):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        settings = json.dumps(env_kwargs, sort_keys=True)
        self.file = h5py.File(path, "a")
        self.data = self.file.require_group("data")
        self.seeds = {int(group.attrs["seed"]) for name, group in self.data.items()
                      if name.startswith("demo_")}
        if self.seeds:
            held = (self.data.attrs.get("env_id"), self.data.attrs.get("env_kwargs"))
            if held != (env_id, settings):
                self.file.close()
                raise DemoFileMismatch(
                    f"{path} already holds demos of {held[0]} with env settings {held[1]}, "
                    f"not of {env_id} with {settings}: choose another --out")
        self.data.attrs.update({
            "env_id": env_id,
            "instruction": instruction,
            "env_kwargs": settings,
            "control_hz": control_hz,
        })
        # the next demo's index: the groups, not the seeds (a file written before resuming
        # existed may hold a seed twice)
        self.count = sum(1 for name in self.data if name.startswith("demo_"))
        self.data.attrs.setdefault("total", 0)

    def write(self, episode: Episode) -> str:
        name = f"demo_{self.count}"
        group = self.data.create_group(name)
        obs_group = group.create_group("obs")
        for key, values in episode.flat_observations().items():
            if values.dtype == np.uint8:  # images: compress frame by frame
                obs_group.create_dataset(key, data=values, chunks=(1, *values.shape[1:]),
                                         compression="gzip", compression_opts=4)
            else:
                obs_group.create_dataset(key, data=values.astype(np.float32))
        steps = len(episode.actions)
        group.create_dataset("actions", data=np.stack(episode.actions))
        group.create_dataset("rewards", data=np.asarray(episode.rewards, dtype=np.float32))
        dones = np.zeros(steps, dtype=np.uint8)
        dones[-1] = 1
        group.create_dataset("dones", data=dones)
        group.attrs.update({
            "num_samples": steps,
            "seed": episode.seed,
            "success": episode.success,
            "cumulative_reward": float(np.sum(episode.rewards)),
        })
        self.data.attrs["total"] = int(self.data.attrs["total"]) + steps
        self.seeds.add(episode.seed)
        self.count += 1
        self.file.flush()
        return name

    def close(self) -> None:
        self.file.close()

    def __enter__(self) -> DemoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_demo(path: str | Path, index: int) -> dict[str, Any]:
    """Demo ``index`` of an HDF5 file as numpy arrays: ``obs`` (dict), ``actions``, ``rewards``
    and the attributes ``seed``, ``success``."""
    with h5py.File(path, "r") as file:
        group = file[f"data/demo_{index}"]
        return {
            "obs": {key: group["obs"][key][()] for key in group["obs"]},
            "actions": group["actions"][()],
            "rewards": group["rewards"][()],
            "seed": int(group.attrs["seed"]),
            "success": bool(group.attrs["success"]),
        }
