"""The ``sb3`` policy: any Stable-Baselines3 agent, acting deterministically."""

from .policy import SB3Policy

__all__ = ["SB3Policy"]
