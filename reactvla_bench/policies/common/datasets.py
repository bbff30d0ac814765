"""Training samples from demonstration HDF5 files (the robomimic layout of ``demos.py``,
or LIBERO's own released files, whose observations are mapped to our schema).

A sample is the observation at step t (or the ``n_obs`` observations t - n_obs + 1 .. t, as
Diffusion Policy takes) and the action chunk that starts with the oldest of them and runs for
H steps. Indices before the demo's start repeat its first frame and those past its end repeat
its last action (the robot holds), as Diffusion Policy's edge padding does; ``action_is_pad``
marks the repeated actions for losses that mask them (ACT's L1). Everything is loaded into
memory once: 50 RoboIMI demos of 400 steps with three 96x96 cameras take about 1.7 GB.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import torch
import torch.nn.functional as F

# LIBERO's HDF5 files (libero/scripts/create_dataset.py) name the cameras after robosuite's
# and store frames as rendered, bottom-up; ours are rotated 180 degrees like every VLA
# pipeline's (envs/libero_wrappers/env.py). Their state is ee_states (position and
# axis-angle) and gripper_states: the 8-D state of our LIBERO envs.
LIBERO_CAMERAS = {"agentview": "agentview_rgb", "wrist": "eye_in_hand_rgb"}


def demo_state(obs: h5py.Group, where: str) -> np.ndarray:
    if "state" in obs:
        return obs["state"][()]
    if "ee_states" in obs and "gripper_states" in obs:
        return np.concatenate([obs["ee_states"][()], obs["gripper_states"][()]], axis=1)
    if {"ee_pos", "ee_ori", "gripper_states"} <= set(obs):
        return np.concatenate([obs["ee_pos"][()], obs["ee_ori"][()],
                               obs["gripper_states"][()]], axis=1)
    raise ValueError(f"{where} has no obs/state (nor LIBERO's ee_states and gripper_states)")


def demo_frames(obs: h5py.Group, camera: str, where: str) -> np.ndarray:
    if camera in obs:
        return obs[camera][()]
    libero_key = LIBERO_CAMERAS.get(camera)
    if libero_key is not None and libero_key in obs:
        return np.ascontiguousarray(obs[libero_key][()][:, ::-1, ::-1])
    raise ValueError(f"{where} has no camera {camera!r} (it has {sorted(obs)})")


def file_instruction(data: h5py.Group) -> str:
    if "instruction" in data.attrs:
        return str(data.attrs["instruction"])
    if "problem_info" in data.attrs:  # LIBERO: JSON with the task's language
        return str(json.loads(data.attrs["problem_info"]).get("language_instruction", ""))
    return ""


@dataclass
class DemoDataset:
    states: torch.Tensor  # (N, S) float32
    actions: torch.Tensor  # (N, A) float32
    env_states: torch.Tensor | None  # (N, E)
    images: dict[str, torch.Tensor]  # camera -> (N, 3, H, W) uint8
    chunk_index: torch.Tensor  # (N, H) long: the rows of each sample's action chunk
    chunk_pad: torch.Tensor  # (N, H) bool: True where the chunk ran outside its demo
    obs_index: torch.Tensor  # (N, n_obs) long: the rows of each sample's observations
    sample_rows: torch.Tensor  # (M,) long: the rows that serve as samples
    instructions: list[str]  # per sample
    env_id: str

    def __len__(self) -> int:
        return self.sample_rows.shape[0]

    @property
    def n_obs(self) -> int:
        return self.obs_index.shape[1]

    def batch(self, indices: torch.Tensor, device: torch.device | str = "cpu") -> dict:
        """Samples ``indices`` (in 0 .. len - 1); observations are (B, ...) for n_obs = 1
        and (B, n_obs, ...) otherwise."""
        indices = self.sample_rows[indices]
        rows = self.obs_index[indices]  # (B, n_obs)
        if self.n_obs == 1:
            rows = rows[:, 0]
        batch = {
            "state": self.states[rows].to(device),
            "actions": self.actions[self.chunk_index[indices]].to(device),  # (B, H, A)
            "action_is_pad": self.chunk_pad[indices].to(device),
            "instruction": [self.instructions[i] for i in indices.tolist()],
            "images": {camera: frames[rows].to(device).float() / 255.0
                       for camera, frames in self.images.items()},
        }
        if self.env_states is not None:
            batch["env_state"] = self.env_states[rows].to(device)
        return batch


def resize_frames(frames: np.ndarray, size: int) -> torch.Tensor:
    """(T, H, W, 3) uint8 -> (T, 3, size, size) uint8, area-averaged when shrinking."""
    tensor = torch.from_numpy(frames).permute(0, 3, 1, 2)
    if tensor.shape[-1] == size and tensor.shape[-2] == size:
        return tensor.contiguous()
    resized = F.interpolate(tensor.float(), size=(size, size), mode="area")
    return resized.round().clamp(0, 255).to(torch.uint8)


def load_demos(paths: list[str | Path], horizon: int, cameras: tuple[str, ...] = (),
               image_size: int = 96, use_env_state: bool = False,
               n_obs: int = 1, drop_last: int = 0) -> DemoDataset:
    """``drop_last`` leaves each demo's last steps out as samples, so fewer chunks are
    mostly padding (LeRobot's Diffusion Policy: ``drop_n_last_frames`` = 7)."""
    if n_obs < 1 or horizon < n_obs:
        raise ValueError(f"need 1 <= n_obs <= horizon, got n_obs={n_obs}, horizon={horizon}")
    states, actions, env_states, chunk_rows, instructions = [], [], [], [], []
    chunk_pads, obs_rows, sample_rows = [], [], []
    images: dict[str, list[torch.Tensor]] = {camera: [] for camera in cameras}
    offset, env_id = 0, ""
    for path in paths:
        with h5py.File(path, "r") as file:
            data = file["data"]
            env_id = env_id or str(data.attrs.get("env_id", ""))
            instruction = file_instruction(data)
            names = sorted((n for n in data if n.startswith("demo_")),
                           key=lambda n: int(n.split("_")[1]))
            if not names:
                raise ValueError(f"{path} holds no demos")
            for name in names:
                group = data[name]
                length = int(group["actions"].shape[0])
                where = f"{path}:{name}"
                states.append(torch.from_numpy(
                    demo_state(group["obs"], where).astype(np.float32)))
                actions.append(torch.from_numpy(group["actions"][()].astype(np.float32)))
                if use_env_state:
                    if "env_state" not in group["obs"]:
                        raise ValueError(f"{path}:{name} has no obs/env_state")
                    env_states.append(torch.from_numpy(
                        group["obs/env_state"][()].astype(np.float32)))
                for camera in cameras:
                    images[camera].append(resize_frames(
                        demo_frames(group["obs"], camera, where), image_size))
                first = torch.arange(length)[:, None] - (n_obs - 1)  # oldest observed step
                steps = first + torch.arange(horizon)[None]
                chunk_rows.append(offset + steps.clamp(0, length - 1))
                chunk_pads.append((steps < 0) | (steps > length - 1))
                obs_rows.append(offset + (first + torch.arange(n_obs)[None]).clamp(min=0))
                sample_rows.append(offset + torch.arange(max(length - drop_last, 1)))
                instructions += [instruction] * length
                offset += length
    return DemoDataset(
        states=torch.cat(states), actions=torch.cat(actions),
        env_states=torch.cat(env_states) if use_env_state else None,
        images={camera: torch.cat(frames) for camera, frames in images.items()},
        chunk_index=torch.cat(chunk_rows), chunk_pad=torch.cat(chunk_pads),
        obs_index=torch.cat(obs_rows), sample_rows=torch.cat(sample_rows),
        instructions=instructions, env_id=env_id,
    )
