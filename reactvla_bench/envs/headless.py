"""Pick MuJoCo's EGL backend on a machine without a display, before MuJoCo is imported."""

from __future__ import annotations

import os
import sys


def use_egl_when_headless() -> None:
    """Default ``MUJOCO_GL`` to ``egl`` on Linux with no ``DISPLAY``.

    MuJoCo reads ``MUJOCO_GL`` when it is first imported; its default (GLFW) cannot open a
    context without an X server, which is where benchmarks usually run. An explicit
    ``MUJOCO_GL`` is always respected.
    """
    if sys.platform.startswith("linux") and "MUJOCO_GL" not in os.environ \
            and not os.environ.get("DISPLAY") and "mujoco" not in sys.modules:
        os.environ["MUJOCO_GL"] = "egl"
