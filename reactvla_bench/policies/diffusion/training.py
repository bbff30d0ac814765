"""``reactvla-bench train --policy diffusion``: the shared loop with Diffusion Policy's model
and samples (n_obs = 2 observations, the horizon starting at the older one)."""

from __future__ import annotations

from ..common.training import Recipe, TrainResult
from ..common.training import train as train_recipe
from .configuration_diffusion import DiffusionConfig, preset
from .modeling_diffusion import DiffusionPolicyModel


def samples(config: DiffusionConfig) -> dict:
    return {"horizon": config.horizon, "cameras": config.cameras,
            "image_size": config.image_size, "n_obs": config.n_obs,
            "drop_last": config.drop_last, "use_env_state": config.use_env_state}


RECIPE = Recipe(policy="diffusion", preset=preset, config_from_dict=DiffusionConfig.from_dict,
                build=DiffusionPolicyModel, samples=samples)


def train(data: list[str], out: str, **kwargs) -> TrainResult:
    return train_recipe(RECIPE, data, out, **kwargs)
