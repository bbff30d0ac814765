"""ReactVLA behind the policy protocol: ``make_policy("reactvla", checkpoint=DIR)``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from ..base import TaskSpec


class ReactVLAPolicy:
    """Runs a trained ReactVLA checkpoint: one encoding and ``inference_steps`` network
    evaluations per call, returning the first ``n_action_steps`` of the predicted chunk."""

    def __init__(self, checkpoint: str | None = None, device: str = "cpu",
                 inference_steps: int | None = None, seed: int = 0):
        if checkpoint is None:
            raise ValueError("policy 'reactvla' needs --checkpoint DIR (a folder written by "
                             "reactvla-bench train --policy reactvla)")
        if not Path(checkpoint).is_dir():
            raise FileNotFoundError(f"ReactVLA checkpoint {checkpoint!r} is not a folder")
        from .checkpoint import load_checkpoint

        self.device = torch.device(device)
        self.model, self.meta = load_checkpoint(checkpoint, self.device)
        self.config = self.model.config
        self.inference_steps = inference_steps or self.config.inference_steps
        if self.inference_steps < 1:
            raise ValueError(f"inference_steps must be at least 1, got {self.inference_steps}")
        self.seed = seed
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.instruction = ""
        keys = ["state"]
        if self.config.uses_images:
            keys.insert(0, "images")
        if self.config.use_env_state:
            keys.append("env_state")
        self.required_obs = tuple(keys)
        # Ask the env for frames of the size the model was trained on: no resizing per call.
        self.env_kwargs = {"image_size": self.config.image_size} if self.config.uses_images \
            else {}

    def num_parameters(self) -> int:
        return self.model.parameter_counts()["total"]

    def check_spaces(self, observation_space: Any, action_space: Any, env_id: str) -> None:
        """A clear error when the checkpoint was trained for other observations or actions."""
        problems = []
        if action_space.shape != (self.config.action_dim,):
            problems.append(f"actions {action_space.shape} vs trained ({self.config.action_dim},)")
        spaces = observation_space.spaces
        if spaces["state"].shape != (self.config.state_dim,):
            problems.append(f"state {spaces['state'].shape} vs trained "
                            f"({self.config.state_dim},)")
        if self.config.use_env_state and ("env_state" not in spaces or spaces["env_state"].shape
                                          != (self.config.env_state_dim,)):
            problems.append(f"env_state vs trained ({self.config.env_state_dim},)")
        if self.config.uses_images:
            missing = set(self.config.cameras) - set(spaces.get("images", {}).spaces
                                                     if "images" in spaces else ())
            if missing:
                problems.append(f"cameras {sorted(missing)} missing")
        trained_on = self.config.extras.get("env_id")
        if problems:
            raise ValueError(f"ReactVLA checkpoint (trained on {trained_on}) does not fit "
                             f"{env_id}: " + "; ".join(problems))

    def reset(self, task: TaskSpec) -> None:
        self.instruction = task.instruction
        self.generator.manual_seed(self.seed * 1_000_003 + (task.seed or 0))

    def _batch(self, obs: dict) -> dict:
        state = torch.as_tensor(np.asarray(obs["state"], np.float32), device=self.device)[None]
        batch = {"state": state, "instruction": [self.instruction]}
        if self.config.use_env_state:
            batch["env_state"] = torch.as_tensor(np.asarray(obs["env_state"], np.float32),
                                                 device=self.device)[None]
        if self.config.uses_images:
            images = {}
            size = self.config.image_size
            for camera in self.config.cameras:
                frame = torch.as_tensor(obs["images"][camera], device=self.device)
                frame = frame.permute(2, 0, 1)[None].float() / 255.0  # (1, 3, H, W)
                if frame.shape[-1] != size or frame.shape[-2] != size:
                    frame = F.interpolate(frame, size=(size, size), mode="area")
                images[camera] = frame
            batch["images"] = images
        return batch

    @torch.inference_mode()
    def infer(self, obs: dict) -> np.ndarray:
        chunk = self.model.generate(self._batch(obs), self.inference_steps,
                                    generator=self.generator)
        return chunk[0, : self.config.n_action_steps].float().cpu().numpy()
