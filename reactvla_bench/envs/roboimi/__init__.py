"""RoboIMI: the dual-arm MuJoCo platform of the ReactVLA paper, rebuilt from its description.

The env module (and MuJoCo with it) is imported on first use of its names, so that loading
the suite (``suite.py``) at ``import reactvla_bench`` stays cheap.
"""

from ..headless import use_egl_when_headless

use_egl_when_headless()

__all__ = ["CAMERAS", "CONTROL_HZ", "TASKS", "RoboIMIEnv"]


def __getattr__(name: str):
    if name in __all__:
        from . import env

        return getattr(env, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
