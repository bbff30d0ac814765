"""The reactvla-bench observation schema: its keys and the ``obs_mode`` values that select
them (docs/architecture.md, "The observation schema").

An env that speaks the schema (RoboIMI, LIBERO) returns a dict observation with some of
``images`` (a dict camera -> uint8 (H, W, 3)), ``state`` (float32 proprioception) and
``env_state`` (float32 privileged object state), and takes an ``obs_mode`` argument that
says which: rendering costs most, so an env renders only when the mode asks for images.
"""

from __future__ import annotations

from collections.abc import Iterable

OBS_KEYS = ("images", "state", "env_state")

# obs_mode -> the observation keys it provides
OBS_MODES = {
    "pixels": ("images", "state"),
    "state": ("state", "env_state"),
    "all": ("images", "state", "env_state"),
}


def obs_mode_for(keys: Iterable[str]) -> str:
    """The cheapest ``obs_mode`` that provides every key in ``keys``: one that renders only
    when images are asked for."""
    keys = set(keys)
    unknown = keys - set(OBS_KEYS)
    if unknown:
        raise ValueError(f"unknown observation keys {sorted(unknown)}; the schema has "
                         f"{', '.join(OBS_KEYS)}")
    if "images" in keys:
        return "all" if "env_state" in keys else "pixels"
    return "state"


def check_obs_mode(obs_mode: str) -> None:
    """ValueError naming the valid modes when ``obs_mode`` is not one."""
    if obs_mode not in OBS_MODES:
        raise ValueError(f"obs_mode must be one of {tuple(OBS_MODES)}, got {obs_mode!r}")
