"""Diffusion Policy behind the policy protocol: ``make_policy("diffusion", checkpoint=DIR)``,
with ``--policy-kwargs sampler=ddim inference_steps=10`` for the faster sampler and
``n_action_steps=15`` for every action the horizon predicts from the newest observation on
(horizon - n_obs + 1: 16 - 2 + 1 = 15 for the reference's horizon 16 and n_obs 2), and
``weak_checkpoint=DIR`` for ``infer_samples(obs, n, weak=True)`` (``--executor bid:k=K``)."""

from __future__ import annotations

import numpy as np
import torch

from ..common.guidance import sample_diffusion_guided
from ..common.noise import normal
from ..common.policy import CheckpointPolicy, GuidedSampling, fill_rows

# infer_samples' helpers, shared with ReactVLA's (no policy-specific code in them)
from ..reactvla.policy import WEAK_FIELDS, load_weak, sample_batch, sample_count, sampling_model
from .checkpoint import load_checkpoint
from .configuration_diffusion import SAMPLERS


class DiffusionPolicy(GuidedSampling, CheckpointPolicy):
    name = "diffusion"
    loader = staticmethod(load_checkpoint)

    def __init__(self, checkpoint: str | None = None, device: str = "cpu",
                 sampler: str | None = None, inference_steps: int | None = None,
                 seed: int = 0, batch_rows: int = 0, n_action_steps: int | None = None,
                 weak_checkpoint: str | None = None):
        super().__init__(checkpoint, device, seed, batch_rows)
        self.weak_model = None if weak_checkpoint is None else \
            load_weak(self, weak_checkpoint, WEAK_FIELDS + ("train_timesteps",))
        # the executed actions start at index n_obs - 1 (``finish``), so at most
        # horizon - n_obs + 1 of them follow
        most = self.config.horizon - self.config.n_obs + 1
        self.n_action_steps = self.config.n_action_steps if n_action_steps is None \
            else n_action_steps
        if isinstance(self.n_action_steps, bool) or not isinstance(self.n_action_steps, int) \
                or not 1 <= self.n_action_steps <= most:
            raise ValueError(f"n_action_steps must be an integer in 1..{most} (horizon - "
                             f"n_obs + 1), got {self.n_action_steps!r}")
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
        return row[start: start + self.n_action_steps].float().cpu().numpy()

    @property
    def guide_offset(self) -> int:
        """The prefix's place in the horizon: the newest observation's step, n_obs - 1."""
        return self.config.n_obs - 1

    def generate_guided(self, batch: dict, generators, target: torch.Tensor,
                        mask: torch.Tensor, max_guidance: float, guidance: str) -> torch.Tensor:
        """``DiffusionPolicyModel.generate`` with real-time chunking's guidance
        (``infer_guided``, common/policy.py ``GuidedSampling``: ``capped``, each step's
        coefficient min(1, L w), L the step's flow-time length, or ``pigdm``, L w, the
        ``generate`` guidance; policies/common/guidance.py ``sample_diffusion_guided``): the
        same noise and steps."""
        model, config = self.model, self.config
        cond = model.global_condition(batch)
        rows = cond.shape[0]
        noise = normal((rows, config.horizon, config.action_dim), generators, cond.device)

        def eps_fn(x_t, t):
            return model.unet(x_t, torch.full((rows,), t, device=cond.device), cond)

        sequence = sample_diffusion_guided(eps_fn, model.schedule, noise, self.inference_steps,
                                           self.sampler, target, mask, max_guidance,
                                           guidance, generators)
        return model.normalizer.unnormalize("action", sequence)

    @torch.inference_mode()
    def infer_samples(self, obs: dict, n: int, weak: bool = False) -> np.ndarray:
        """``n`` executable sequences, (n, n_action_steps, action_dim), for one observation:
        the candidates of bidirectional decoding (executors/bid.py). One forward pass of
        batch ``n`` per sampling step: the observation's row repeated, the noise (and
        DDPM's per-step noise) drawn for all rows at once from the episode's generator, so
        every row is an independent draw; ``n = 1`` is ``infer``'s sequence bit for bit
        (with ``batch_rows`` 0, the default). ``weak``: from the weak model
        (``weak_checkpoint``), the observation history left as it was (call it before the
        strong call on the same observation). A call that fails leaves the session as it
        was (history, noise)."""
        model = sampling_model(self, weak)
        rows = sample_count(n)
        before = self.episode_state()
        try:
            batch = fill_rows(sample_batch(self, obs, weak), rows - 1)
            output = model.generate(batch, self.inference_steps, self.sampler,
                                    generator=self.generator)
        except Exception:
            self.restore_episode_state(before)
            raise
        return np.stack([self.finish(row) for row in output])
