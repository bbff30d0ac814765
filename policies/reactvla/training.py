"""``reactvla-bench train --policy reactvla``: AdamW, cosine schedule with warm-up, gradient
clipping, EMA weights, periodic checkpoints and resume."""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from tqdm import tqdm

from reactvla_bench.datasets import load_demos

from .checkpoint import load_optimizer, read_config, save_checkpoint, save_optimizer
from .configuration_reactvla import preset
from .modeling_reactvla import ReactVLA


@dataclass
class TrainResult:
    checkpoint: Path
    steps: int
    seconds: float
    final_loss: float


def cosine_with_warmup(step: int, warmup: int, total: int) -> float:
    """Learning-rate factor: linear warm-up, then cosine decay to zero."""
    if step < warmup:
        return (step + 1) / max(warmup, 1)
    progress = (step - warmup) / max(total - warmup, 1)
    return 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))


@torch.no_grad()
def update_ema(ema: torch.nn.Module, model: torch.nn.Module, decay: float, step: int) -> None:
    # Warm the average up so early checkpoints are not dominated by the initialisation.
    rate = min(decay, (1 + step) / (10 + step))
    for ema_param, param in zip(ema.parameters(), model.parameters(), strict=True):
        if param.requires_grad:
            ema_param.lerp_(param, 1.0 - rate)
    for ema_buffer, buffer in zip(ema.buffers(), model.buffers(), strict=True):
        ema_buffer.copy_(buffer)


def fit_normalizer(model: ReactVLA, dataset) -> None:
    model.normalizer.set_stats("state", dataset.states.min(0).values,
                               dataset.states.max(0).values)
    model.normalizer.set_stats("action", dataset.actions.min(0).values,
                               dataset.actions.max(0).values)
    if dataset.env_states is not None:
        model.normalizer.set_stats("env_state", dataset.env_states.min(0).values,
                                   dataset.env_states.max(0).values)


def train(data: list[str], out: str, config_name: str = "small", steps: int = 5000,
          batch_size: int | None = None, device: str = "cpu", resume: bool = False,
          seed: int = 0, checkpoint_every: int = 1000, progress: bool = True,
          **overrides) -> TrainResult:
    out_dir = Path(out)
    training_dir = out_dir / "training"
    if resume and (training_dir / "training_state.json").is_file():
        config, _ = read_config(out_dir)
    else:
        resume = False
        config = preset(config_name, **overrides)
    dataset = load_demos(data, config.horizon, config.cameras if config.uses_images else (),
                         config.image_size, config.use_env_state)
    if not resume:
        config = config.with_overrides(
            state_dim=dataset.states.shape[1], action_dim=dataset.actions.shape[1],
            env_state_dim=0 if dataset.env_states is None else dataset.env_states.shape[1],
            instructions=tuple(sorted(set(dataset.instructions))),
            extras={**config.extras, "env_id": dataset.env_id},
        )
    batch_size = batch_size or config.batch_size
    torch.manual_seed(seed)
    model = ReactVLA(config).to(device)
    fit_normalizer(model, dataset)
    ema = copy.deepcopy(model).requires_grad_(False)
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(trainable, lr=config.learning_rate, betas=config.betas,
                                  weight_decay=config.weight_decay)
    start_step = 0
    if resume:
        model.load_state_dict(load_file(str(training_dir / "model.safetensors")))
        ema.load_state_dict(load_file(str(out_dir / "model.safetensors")))
        start_step = load_optimizer(training_dir, optimizer)["step"]
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: cosine_with_warmup(s, config.warmup_steps, steps),
        last_epoch=start_step - 1)
    generator = torch.Generator().manual_seed(seed + start_step)
    model.train()
    began = time.perf_counter()
    loss_value = float("nan")

    def save(step: int) -> None:
        save_checkpoint(out_dir, ema, config, {"train_steps": step, "batch_size": batch_size,
                                               "data": [str(p) for p in data]})
        training_dir.mkdir(parents=True, exist_ok=True)
        save_file({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()},
                  training_dir / "model.safetensors")
        save_optimizer(training_dir, optimizer, {"step": step, "seed": seed})

    bar = tqdm(range(start_step, steps), initial=start_step, total=steps, disable=not progress,
               desc="train reactvla", unit="step")
    for step in bar:
        indices = torch.randint(len(dataset), (batch_size,), generator=generator)
        terms = model.loss(dataset.batch(indices, device), generator=None)
        optimizer.zero_grad(set_to_none=True)
        terms.loss.backward()
        torch.nn.utils.clip_grad_norm_(trainable, config.grad_clip)
        optimizer.step()
        scheduler.step()
        update_ema(ema, model, config.ema_decay, step)
        loss_value = terms.loss.item()
        bar.set_postfix(loss=f"{loss_value:.4f}", lr=f"{scheduler.get_last_lr()[0]:.2e}")
        if (step + 1) % checkpoint_every == 0 and step + 1 < steps:
            save(step + 1)
    bar.close()
    save(steps)
    return TrainResult(out_dir, steps - start_step, time.perf_counter() - began, loss_value)
