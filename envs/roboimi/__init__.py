"""RoboIMI: the dual-arm MuJoCo platform of the ReactVLA paper, rebuilt from its description."""

from .env import CAMERAS, CONTROL_HZ, TASKS, RoboIMIEnv

__all__ = ["CAMERAS", "CONTROL_HZ", "TASKS", "RoboIMIEnv"]
