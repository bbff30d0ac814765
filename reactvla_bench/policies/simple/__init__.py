"""Reference policies that need no training: scripted expert, random, hold and replay."""

from .policies import HoldPolicy, RandomPolicy, ReplayPolicy, ScriptedPolicy

__all__ = ["HoldPolicy", "RandomPolicy", "ReplayPolicy", "ScriptedPolicy"]
