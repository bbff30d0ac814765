"""Checkpoints of the learned policies: a folder with ``config.json`` (the policy's name, its
config and provenance) and ``model.safetensors`` (weights and normalisation buffers), never a
pickle, so loading runs no code. Training state for resuming (raw weights, optimiser moments,
step) sits in ``training/`` in the same formats."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

FORMAT_VERSION = 1


def save_weights(module: torch.nn.Module, path: Path) -> None:
    save_file({key: value.detach().cpu().contiguous()
               for key, value in module.state_dict().items()}, path)


def save_checkpoint(folder: str | Path, model: torch.nn.Module, policy: str, config: Any,
                    extra: dict[str, Any] | None = None) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    save_weights(model, folder / "model.safetensors")
    meta = {"format_version": FORMAT_VERSION, "policy": policy, "config": config.to_dict(),
            **(extra or {})}
    (folder / "config.json").write_text(json.dumps(meta, indent=2, sort_keys=True))
    return folder


def read_meta(folder: str | Path, policy: str) -> dict[str, Any]:
    """The checkpoint's metadata, after checking it is a ``policy`` checkpoint."""
    path = Path(folder) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{folder} is not a {policy} checkpoint (no config.json)")
    meta = json.loads(path.read_text())
    if meta.get("policy") != policy:
        raise ValueError(f"{folder} holds a {meta.get('policy')!r} checkpoint, not {policy}")
    return meta


def load_weights(model: torch.nn.Module, folder: str | Path, device: str | torch.device,
                 name: str = "model.safetensors") -> torch.nn.Module:
    state = load_file(str(Path(folder) / name), device=str(device))
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ValueError(f"checkpoint {folder} does not match its config: missing "
                         f"{missing[:5]}, unexpected {unexpected[:5]}")
    return model


def save_optimizer(folder: Path, optimizer: torch.optim.Optimizer, state: dict) -> None:
    """Optimiser moments as safetensors and the rest (groups, step) as JSON."""
    folder.mkdir(parents=True, exist_ok=True)
    optimizer_state = optimizer.state_dict()
    tensors = {}
    for index, values in optimizer_state["state"].items():
        for name, value in values.items():
            tensors[f"{index}.{name}"] = torch.as_tensor(value).detach().cpu().contiguous()
    save_file(tensors, folder / "optimizer.safetensors")
    (folder / "training_state.json").write_text(json.dumps(
        {**state, "param_groups": optimizer_state["param_groups"]}, indent=2))


def load_optimizer(folder: Path, optimizer: torch.optim.Optimizer) -> dict:
    state = json.loads((folder / "training_state.json").read_text())
    tensors = load_file(str(folder / "optimizer.safetensors"))
    per_param: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        index, name = key.split(".", 1)
        per_param.setdefault(int(index), {})[name] = value
    optimizer.load_state_dict({"state": per_param, "param_groups": state.pop("param_groups")})
    return state
