"""The training loop every learned policy shares (``reactvla-bench train --policy P``):
AdamW, cosine schedule with linear warm-up, gradient clipping, EMA weights, periodic
checkpoints and resume. A policy brings a ``Recipe``: its configs, its model (which owns a
``normalizer`` and a ``loss(batch)``), and what samples it reads."""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from .checkpoint import (
    load_optimizer,
    load_weights,
    read_meta,
    save_checkpoint,
    save_optimizer,
    save_weights,
)
from .datasets import load_demos
from .normalize import fit_normalizer


@dataclass(frozen=True)
class Recipe:
    policy: str  # the registry name, written into the checkpoint
    preset: Callable[..., Any]  # (name, **overrides) -> config
    config_from_dict: Callable[[dict], Any]
    build: Callable[[Any], torch.nn.Module]  # config -> model
    samples: Callable[[Any], dict]  # config -> keyword arguments of ``load_demos``


@dataclass
class TrainResult:
    checkpoint: Path
    steps: int
    seconds: float
    final_loss: float


def cosine_with_warmup(step: int, warmup: int, total: int, schedule: str = "cosine") -> float:
    """Learning-rate factor: linear warm-up, then cosine decay to zero (or, ``constant``,
    the full rate)."""
    if step < warmup:
        return (step + 1) / max(warmup, 1)
    if schedule == "constant":
        return 1.0
    progress = (step - warmup) / max(total - warmup, 1)
    return 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))


@torch.no_grad()
def update_ema(ema: torch.nn.Module, model: torch.nn.Module, decay: float, step: int) -> None:
    # Warm the average up so early checkpoints are not dominated by the initialisation;
    # decay 0 keeps the raw weights (ACT trains without an average).
    rate = min(decay, (1 + step) / (10 + step))
    for ema_param, param in zip(ema.parameters(), model.parameters(), strict=True):
        if param.requires_grad:
            ema_param.lerp_(param, 1.0 - rate)
    for ema_buffer, buffer in zip(ema.buffers(), model.buffers(), strict=True):
        ema_buffer.copy_(buffer)


def data_fields(config: Any, dataset) -> dict[str, Any]:
    """The config fields that come from the demonstrations."""
    return {
        "state_dim": dataset.states.shape[1], "action_dim": dataset.actions.shape[1],
        "env_state_dim": 0 if dataset.env_states is None else dataset.env_states.shape[1],
        "instructions": tuple(sorted(set(dataset.instructions))),
        "extras": {**config.extras, "env_id": dataset.env_id},
    }


def train(recipe: Recipe, data: list[str], out: str, config_name: str = "small",
          steps: int = 5000, batch_size: int | None = None, device: str = "cpu",
          resume: bool = False, seed: int = 0, checkpoint_every: int = 1000,
          progress: bool = True, **overrides) -> TrainResult:
    out_dir = Path(out)
    training_dir = out_dir / "training"
    if resume and (training_dir / "training_state.json").is_file():
        config = recipe.config_from_dict(read_meta(out_dir, recipe.policy)["config"])
    else:
        resume = False
        config = recipe.preset(config_name, **overrides)
    dataset = load_demos(data, **recipe.samples(config))
    if not resume:
        config = config.with_overrides(**data_fields(config, dataset))
    batch_size = batch_size or config.batch_size
    torch.manual_seed(seed)
    model = recipe.build(config).to(device)
    fit_normalizer(model.normalizer, dataset)
    ema = copy.deepcopy(model).requires_grad_(False)
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(trainable, lr=config.learning_rate, betas=config.betas,
                                  weight_decay=config.weight_decay)
    start_step = 0
    if resume:
        load_weights(model, training_dir, device)
        load_weights(ema, out_dir, device)
        start_step = load_optimizer(training_dir, optimizer)["step"]
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: cosine_with_warmup(s, config.warmup_steps, steps,
                                                config.lr_schedule),
        last_epoch=start_step - 1)
    generator = torch.Generator().manual_seed(seed + start_step)
    model.train()
    began = time.perf_counter()
    loss_value = float("nan")

    def save(step: int) -> None:
        save_checkpoint(out_dir, ema, recipe.policy, config,
                        {"train_steps": step, "batch_size": batch_size,
                         "data": [Path(p).name for p in data]})
        training_dir.mkdir(parents=True, exist_ok=True)
        save_weights(model, training_dir / "model.safetensors")
        save_optimizer(training_dir, optimizer, {"step": step, "seed": seed})

    bar = tqdm(range(start_step, steps), initial=start_step, total=steps, disable=not progress,
               desc=f"train {recipe.policy}", unit="step")
    for step in bar:
        indices = torch.randint(len(dataset), (batch_size,), generator=generator)
        output = model.loss(dataset.batch(indices, device))
        loss = getattr(output, "loss", output)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(trainable, config.grad_clip)
        optimizer.step()
        scheduler.step()
        update_ema(ema, model, config.ema_decay, step)
        loss_value = loss.item()
        bar.set_postfix(loss=f"{loss_value:.4f}", lr=f"{scheduler.get_last_lr()[0]:.2e}")
        if (step + 1) % checkpoint_every == 0 and step + 1 < steps:
            save(step + 1)
    bar.close()
    save(steps)
    return TrainResult(out_dir, steps - start_step, time.perf_counter() - began, loss_value)
