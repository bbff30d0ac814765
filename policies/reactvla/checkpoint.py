"""ReactVLA checkpoints: a folder with ``config.json`` and ``model.safetensors`` (the
normalisation statistics are buffers inside it), never a pickle, so loading runs no code.
Training state for resuming (raw weights, optimiser moments, step) sits in ``training/``
in the same formats."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from .configuration_reactvla import ReactVLAConfig

FORMAT_VERSION = 1


def save_checkpoint(folder: str | Path, model: torch.nn.Module, config: ReactVLAConfig,
                    extra: dict[str, Any] | None = None) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tensors = {key: value.detach().cpu().contiguous() for key, value in
               model.state_dict().items()}
    save_file(tensors, folder / "model.safetensors")
    meta = {"format_version": FORMAT_VERSION, "policy": "reactvla", "config": config.to_dict(),
            **(extra or {})}
    (folder / "config.json").write_text(json.dumps(meta, indent=2, sort_keys=True))
    return folder


def read_config(folder: str | Path) -> tuple[ReactVLAConfig, dict[str, Any]]:
    path = Path(folder) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{folder} is not a ReactVLA checkpoint (no config.json)")
    meta = json.loads(path.read_text())
    if meta.get("policy") != "reactvla":
        raise ValueError(f"{folder} holds a {meta.get('policy')!r} checkpoint, not reactvla")
    return ReactVLAConfig.from_dict(meta["config"]), meta


def load_checkpoint(folder: str | Path, device: str | torch.device = "cpu"):
    """The model of a checkpoint folder, in eval mode, and its metadata."""
    from .modeling_reactvla import ReactVLA

    config, meta = read_config(folder)
    model = ReactVLA(config)
    state = load_file(str(Path(folder) / "model.safetensors"), device=str(device))
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ValueError(f"checkpoint {folder} does not match its config: missing "
                         f"{missing[:5]}, unexpected {unexpected[:5]}")
    return model.to(device).eval(), meta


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
