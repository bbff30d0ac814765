"""RoboIMI: the dual-arm MuJoCo platform of the ReactVLA paper, rebuilt from its description."""

from ..headless import use_egl_when_headless

use_egl_when_headless()

from .env import CAMERAS, CONTROL_HZ, TASKS, RoboIMIEnv  # noqa: E402 (after the GL choice)

__all__ = ["CAMERAS", "CONTROL_HZ", "TASKS", "RoboIMIEnv"]
