"""ACT checkpoints, in the shared format of ``policies/common/checkpoint.py``."""

from __future__ import annotations

from pathlib import Path

import torch

from ..common.checkpoint import load_weights, read_meta
from .configuration_act import ACTConfig

POLICY = "act"


def load_checkpoint(folder: str | Path, device: str | torch.device = "cpu"):
    from .modeling_act import ACT

    meta = read_meta(folder, POLICY)
    model = load_weights(ACT(ACTConfig.from_dict(meta["config"])), folder, device)
    return model.to(device).eval(), meta
