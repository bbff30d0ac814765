"""Diffusion Policy behind the policy protocol: ``make_policy("diffusion", checkpoint=DIR)``,
with ``--policy-kwargs sampler=ddim inference_steps=10`` for the faster sampler."""

from __future__ import annotations

import numpy as np
import torch

from ..common.guidance import guidance_target
from ..common.policy import CheckpointPolicy
from .checkpoint import load_checkpoint
from .configuration_diffusion import SAMPLERS


class DiffusionPolicy(CheckpointPolicy):
    name = "diffusion"
    loader = staticmethod(load_checkpoint)

    def __init__(self, checkpoint: str | None = None, device: str = "cpu",
                 sampler: str | None = None, inference_steps: int | None = None,
                 seed: int = 0, batch_rows: int = 0):
        super().__init__(checkpoint, device, seed, batch_rows)
        self.sampler = sampler or self.config.sampler
        if self.sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {self.sampler!r}")
        self.inference_steps = inference_steps or self.config.inference_steps
        if not 1 <= self.inference_steps <= self.config.train_timesteps:
            raise ValueError(f"inference_steps must be in 1..{self.config.train_timesteps}, "
                             f"got {self.inference_steps}")

    def generate(self, batch: dict, generators) -> torch.Tensor:
        return self.model.generate(batch, self.inference_steps, self.sampler,
                                   generator=generators)

    def finish(self, row: torch.Tensor) -> np.ndarray:
        start = self.config.n_obs - 1  # the newest observation's step
        return row[start: start + self.config.n_action_steps].float().cpu().numpy()

    @torch.no_grad()  # not inference_mode: the guidance differentiates through the network
    def infer_guided(self, obs: dict, prefix: np.ndarray, weights: np.ndarray,
                     max_guidance: float) -> np.ndarray:
        """A sequence guided towards ``prefix`` (env actions for the steps from this
        observation on, index n_obs - 1 of the horizon) under ``weights``: real-time
        chunking (executors/rtc.py)."""
        start = self.config.n_obs - 1
        target, mask = guidance_target(self.model.normalizer.normalize, prefix, weights,
                                       self.config.horizon, start, self.device)
        sequence = self.model.generate(self.batch(obs), self.inference_steps, self.sampler,
                                       generator=self.generator,
                                       guidance=(target, mask, max_guidance))
        return sequence[0, start: start + self.config.n_action_steps].float().cpu().numpy()
