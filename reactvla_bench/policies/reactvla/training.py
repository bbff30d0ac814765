"""``reactvla-bench train --policy reactvla``: the shared loop of ``policies/common/training.py``
with ReactVLA's model, configs and samples (n_obs = 1, chunks of H actions)."""

from __future__ import annotations

from ..common.training import Recipe, TrainResult
from ..common.training import train as train_recipe
from .configuration_reactvla import ReactVLAConfig, preset
from .modeling_reactvla import ReactVLA


def samples(config: ReactVLAConfig) -> dict:
    return {"horizon": config.horizon, "cameras": config.cameras if config.uses_images else (),
            "image_size": config.image_size, "use_env_state": config.use_env_state}


RECIPE = Recipe(policy="reactvla", preset=preset, config_from_dict=ReactVLAConfig.from_dict,
                build=ReactVLA, samples=samples)


def train(data: list[str], out: str, **kwargs) -> TrainResult:
    return train_recipe(RECIPE, data, out, **kwargs)
