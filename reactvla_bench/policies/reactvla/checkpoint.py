"""ReactVLA checkpoints, in the shared format of ``policies/common/checkpoint.py``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from ..common.checkpoint import load_weights, read_meta
from ..common.checkpoint import save_checkpoint as save_folder
from .configuration_reactvla import ReactVLAConfig

POLICY = "reactvla"


def save_checkpoint(folder: str | Path, model: torch.nn.Module, config: ReactVLAConfig,
                    extra: dict[str, Any] | None = None) -> Path:
    return save_folder(folder, model, POLICY, config, extra)


def read_config(folder: str | Path) -> tuple[ReactVLAConfig, dict[str, Any]]:
    meta = read_meta(folder, POLICY)
    return ReactVLAConfig.from_dict(meta["config"]), meta


def load_checkpoint(folder: str | Path, device: str | torch.device = "cpu"):
    """The model of a checkpoint folder, in eval mode, and its metadata."""
    from .modeling_reactvla import ReactVLA

    config, meta = read_config(folder)
    model = load_weights(ReactVLA(config), folder, device)
    return model.to(device).eval(), meta
