"""Diffusion Policy checkpoints, in the shared format of ``policies/common/checkpoint.py``."""

from __future__ import annotations

from pathlib import Path

import torch

from ..common.checkpoint import load_weights, read_meta
from .configuration_diffusion import DiffusionConfig

POLICY = "diffusion"


def load_checkpoint(folder: str | Path, device: str | torch.device = "cpu"):
    from .modeling_diffusion import DiffusionPolicyModel

    meta = read_meta(folder, POLICY)
    model = DiffusionPolicyModel(DiffusionConfig.from_dict(meta["config"]))
    return load_weights(model, folder, device).to(device).eval(), meta
