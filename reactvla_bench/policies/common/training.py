"""The training loop every learned policy shares (``reactvla-bench train --policy P``):
AdamW, cosine schedule with linear warm-up, gradient clipping, EMA weights, periodic
checkpoints and resume; with validation demos, the validation loss at every checkpoint;
with ``snapshots``, every checkpoint kept for selection. A policy brings a ``Recipe``: its
configs, its model (which owns a ``normalizer`` and a ``loss(batch)``), and what samples it
reads.

``OUT/training/log.csv`` gets a line per checkpoint: the step, the training wall-clock so
far (saving and validation left out), the learning rate, the mean training loss since the
last line and the validation loss (of the averaged weights that the checkpoint holds, in
eval mode, on a fixed spread of at most ``VALIDATION_SAMPLES`` validation samples with
fixed noise: comparable across steps).
"""

from __future__ import annotations

import copy
import csv
import inspect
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
    best_validation: tuple[int, float] | None = None  # (step, loss) of the lowest


VALIDATION_SAMPLES = 512
LOG_COLUMNS = ("step", "wall_s", "lr", "train_loss", "val_loss")


@torch.no_grad()
def validation_loss(model: torch.nn.Module, dataset, device: str, batch_size: int,
                    seed: int = 0) -> float:
    """The mean loss of ``model`` in eval mode over an even spread of the dataset's samples,
    with the noise of a fixed seed (the training RNG is left as it was)."""
    count = min(len(dataset), VALIDATION_SAMPLES)
    indices = torch.linspace(0, len(dataset) - 1, count).round().long()
    was_training = model.training
    model.eval()
    total = 0.0
    takes_generator = "generator" in inspect.signature(model.loss).parameters
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        generator = torch.Generator().manual_seed(seed)
        for chunk in indices.split(batch_size):
            batch = dataset.batch(chunk, device)
            # a loss without a generator argument draws from the global RNG, seeded above
            output = model.loss(batch, generator) if takes_generator else model.loss(batch)
            total += float(getattr(output, "loss", output)) * len(chunk)
    model.train(was_training)
    return total / count


def read_log(out_dir: str | Path) -> list[dict[str, str]]:
    path = Path(out_dir) / "training" / "log.csv"
    if not path.is_file():
        return []
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _append_log(path: Path, values: dict[str, Any]) -> None:
    new = not path.is_file()
    with path.open("a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=LOG_COLUMNS)
        if new:
            writer.writeheader()
        writer.writerow(values)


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
          progress: bool = True, val_data: list[str] | None = None, snapshots: bool = False,
          stop_at: int | None = None, **overrides) -> TrainResult:
    """Train (or, with ``resume``, go on training) ``recipe``'s model on ``data`` into
    ``out``, on a schedule of ``steps`` optimiser steps; with ``stop_at``, stop and save at
    that step of the schedule (a later call with the same ``steps`` and ``resume`` goes on
    from it, as ``benchmarks/train_until_converged.py`` does between its evaluations)."""
    if stop_at is not None and not 0 < stop_at <= steps:
        raise ValueError(f"stop_at must be in 1..steps ({steps}), got {stop_at}")
    end = steps if stop_at is None else stop_at
    out_dir = Path(out)
    training_dir = out_dir / "training"
    if resume and (training_dir / "training_state.json").is_file():
        config = recipe.config_from_dict(read_meta(out_dir, recipe.policy)["config"])
    else:
        resume = False
        config = recipe.preset(config_name, **overrides)
    dataset = load_demos(data, **recipe.samples(config))
    validation = load_demos(val_data, **recipe.samples(config)) if val_data else None
    if not resume:
        config = config.with_overrides(**data_fields(config, dataset))
    batch_size = batch_size or config.batch_size
    torch.manual_seed(seed)
    model = recipe.build(config).to(device)
    # a model that widens its ranges says so (Diffusion Policy's action_margin)
    fit_normalizer(model.normalizer, dataset, getattr(model, "normalizer_margins", dict)())
    ema = copy.deepcopy(model).requires_grad_(False)
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(trainable, lr=config.learning_rate, betas=config.betas,
                                  weight_decay=config.weight_decay)
    start_step = 0
    if resume:
        load_weights(model, training_dir, device)
        load_weights(ema, out_dir, device)
        start_step = load_optimizer(training_dir, optimizer)["step"]
        if start_step >= end:  # already trained this far: nothing to add, nothing to log
            return TrainResult(out_dir, 0, 0.0, float("nan"), _best_validation(out_dir))
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: cosine_with_warmup(s, config.warmup_steps, steps,
                                                config.lr_schedule),
        last_epoch=start_step - 1)
    generator = torch.Generator().manual_seed(seed + start_step)
    model.train()
    began = time.perf_counter()
    loss_value = float("nan")
    earlier = read_log(out_dir) if resume else []
    wall_before = float(earlier[-1]["wall_s"]) if earlier else 0.0
    recent: list[float] = []  # training losses since the last log line
    aside = [0.0]  # seconds spent validating and saving, not training

    def save(step: int) -> None:
        # the validation loss first, then the files, then the log line: a run stopped
        # between two of them resumes from the state before (the step is trained and logged
        # again), never from a state whose log line is missing
        started = time.perf_counter()
        val = validation_loss(ema, validation, device, batch_size) if validation else None
        elapsed = started - began - aside[0]  # training alone: no validation, no saving
        aside[0] += time.perf_counter() - started
        saving = time.perf_counter()
        # the samples an epoch passes over (training windows), for the epochs of a label
        meta = {"train_steps": step, "batch_size": batch_size,
                "data": [Path(p).name for p in data], "train_samples": len(dataset),
                "schedule_steps": steps}
        if val_data:
            meta["val_data"] = [Path(p).name for p in val_data]
        save_checkpoint(out_dir, ema, recipe.policy, config, meta)
        if snapshots:
            save_checkpoint(out_dir / "snapshots" / f"step_{step:06d}", ema, recipe.policy,
                            config, meta)
        training_dir.mkdir(parents=True, exist_ok=True)
        save_weights(model, training_dir / "model.safetensors")
        _append_log(training_dir / "log.csv", {
            "step": step, "wall_s": f"{wall_before + elapsed:.1f}",
            "lr": f"{scheduler.get_last_lr()[0]:.3e}",
            "train_loss": f"{sum(recent) / len(recent):.5f}" if recent else "",
            "val_loss": "" if val is None else f"{val:.5f}"})
        # last: the step a resume starts from
        save_optimizer(training_dir, optimizer, {"step": step, "seed": seed})
        aside[0] += time.perf_counter() - saving
        recent.clear()

    bar = tqdm(range(start_step, end), initial=start_step, total=steps, disable=not progress,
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
        recent.append(loss_value)
        bar.set_postfix(loss=f"{loss_value:.4f}", lr=f"{scheduler.get_last_lr()[0]:.2e}")
        if (step + 1) % checkpoint_every == 0 and step + 1 < end:
            save(step + 1)
    bar.close()
    save(end)
    return TrainResult(out_dir, end - start_step, time.perf_counter() - began, loss_value,
                       _best_validation(out_dir))


def _best_validation(out_dir: Path) -> tuple[int, float] | None:
    logged = [(int(r["step"]), float(r["val_loss"])) for r in read_log(out_dir)
              if r.get("val_loss")]
    return min(logged, key=lambda pair: pair[1]) if logged else None
