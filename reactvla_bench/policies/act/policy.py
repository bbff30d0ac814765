"""ACT behind the policy protocol: ``make_policy("act", checkpoint=DIR)``.

Open-loop by default: one call returns the first ``n_action_steps`` of the k-step chunk.
With ``temporal_ensemble_coeff`` (paper: m = 0.01) it queries every step and executes the
weighted average of every stored prediction for the current step, weights exp(-m i) with
i = 0 the oldest (reference: ``imitate_episodes.py``, ``exp_weights``). The ``ensemble``
executor does the same for any policy, and at zero latency gives ACT's very actions."""

from __future__ import annotations

import numpy as np
import torch

from ...executors.chunking import ensemble_weights
from ..common.policy import CheckpointPolicy
from .checkpoint import load_checkpoint


class TemporalEnsembler:
    """Keeps each chunk with the step it was predicted at; ``action(step)`` averages every
    chunk's prediction for ``step``."""

    def __init__(self, coefficient: float):
        self.coefficient = coefficient
        self.chunks: list[tuple[int, np.ndarray]] = []

    def reset(self) -> None:
        self.chunks.clear()

    def add(self, step: int, chunk: np.ndarray) -> None:
        self.chunks = [(s, c) for s, c in self.chunks if s + len(c) > step]  # still reaching
        self.chunks.append((step, chunk))

    def action(self, step: int) -> np.ndarray:
        predictions = np.stack([c[step - s] for s, c in self.chunks])  # oldest first
        weights = ensemble_weights(len(predictions), self.coefficient)
        return (weights[:, None] * predictions).sum(0).astype(np.float32)


class ACTPolicy(CheckpointPolicy):
    name = "act"
    loader = staticmethod(load_checkpoint)

    def __init__(self, checkpoint: str | None = None, device: str = "cpu",
                 temporal_ensemble_coeff: float | None = None,
                 n_action_steps: int | None = None, seed: int = 0, batch_rows: int = 0):
        super().__init__(checkpoint, device, seed, batch_rows)
        coefficient = temporal_ensemble_coeff if temporal_ensemble_coeff is not None \
            else self.config.temporal_ensemble_coeff
        if coefficient is not None and coefficient < 0:
            raise ValueError(f"temporal_ensemble_coeff must be non-negative, got {coefficient}")
        self.ensembler = TemporalEnsembler(coefficient) if coefficient is not None else None
        self.n_action_steps = n_action_steps or self.config.n_action_steps
        if not 0 < self.n_action_steps <= self.config.chunk_size:
            raise ValueError(f"n_action_steps must be in 1..{self.config.chunk_size}, "
                             f"got {self.n_action_steps}")
        self.step = 0

    def reset(self, task) -> None:
        super().reset(task)
        self.step = 0
        if self.ensembler is not None:
            self.ensembler.reset()

    def fork_state(self) -> None:
        self.step = 0
        if self.ensembler is not None:
            self.ensembler = TemporalEnsembler(self.ensembler.coefficient)

    def generate(self, batch: dict, generators) -> torch.Tensor:
        return self.model.generate(batch)  # z = 0, the prior's mean: no noise

    def finish(self, row: torch.Tensor) -> np.ndarray:
        chunk = row.float().cpu().numpy()
        if self.ensembler is None:
            return chunk[: self.n_action_steps]
        self.ensembler.add(self.step, chunk)
        action = self.ensembler.action(self.step)
        self.step += 1
        return action[None]
