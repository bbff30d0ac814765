"""``reactvla-bench train --policy act``: the shared loop with ACT's model and samples
(n_obs = 1, chunks of k actions with their padding mask)."""

from __future__ import annotations

from ..common.training import Recipe, TrainResult
from ..common.training import train as train_recipe
from .configuration_act import ACTConfig, preset
from .modeling_act import ACT


def samples(config: ACTConfig) -> dict:
    return {"horizon": config.chunk_size, "cameras": config.cameras,
            "image_size": config.image_size, "use_env_state": config.use_env_state}


def build(config: ACTConfig) -> ACT:
    """A new ACT to train, its backbone from ``backbone_weights`` where given (checkpoints
    carry the weights themselves, so loading one does not need the file)."""
    model = ACT(config)
    if config.backbone_weights:
        model.backbone.load_torchvision(config.backbone_weights)
    return model


RECIPE = Recipe(policy="act", preset=preset, config_from_dict=ACTConfig.from_dict, build=build,
                samples=samples)


def train(data: list[str], out: str, **kwargs) -> TrainResult:
    return train_recipe(RECIPE, data, out, **kwargs)
