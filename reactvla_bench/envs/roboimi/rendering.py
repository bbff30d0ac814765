"""Offscreen camera rendering that costs nothing until a frame is asked for.

A GL context (EGL when ``MUJOCO_GL=egl``) is created on the first ``render`` call, one per
frame size, so an environment in ``obs_mode="state"`` never touches OpenGL. ``close`` frees
the contexts explicitly: left to the garbage collector at interpreter shutdown, MuJoCo's EGL
context raises ``EGLError`` from ``__del__``.
"""

from __future__ import annotations

import atexit
import weakref

import mujoco
import numpy as np

RENDER_QUALITIES = ("fast", "high")
_LIVE: weakref.WeakSet[CameraRenderer] = weakref.WeakSet()
_exit_hook_registered = False


def _close_all() -> None:
    """Free contexts that were never closed, before the interpreter tears EGL down."""
    for renderer in list(_LIVE):
        renderer.close()


def _register_exit_hook() -> None:
    # atexit runs its hooks last-registered first. MuJoCo's EGL module registers its own
    # display teardown when the first context is made, so ours must come after that.
    global _exit_hook_registered
    if not _exit_hook_registered:
        atexit.register(_close_all)
        _exit_hook_registered = True


class CameraRenderer:
    """Renders named cameras of ``model`` into uint8 (H, W, 3) arrays.

    ``quality="fast"`` turns shadows and reflections off: on a CPU rasteriser (Mesa llvmpipe)
    a shadow-casting light multiplies the cost of a frame by about 20 (measured by
    benchmarks/roboimi_step_rate.py). ``"high"`` keeps the shadows of the MJCF's key light.
    """

    def __init__(self, model: mujoco.MjModel, quality: str = "fast"):
        if quality not in RENDER_QUALITIES:
            raise ValueError(f"render_quality must be one of {RENDER_QUALITIES}, got {quality!r}")
        self.model = model
        self.quality = quality
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        _LIVE.add(self)

    def _renderer(self, shape: tuple[int, int]) -> mujoco.Renderer:
        renderer = self._renderers.get(shape)
        if renderer is None:
            height, width = shape
            # The offscreen buffer must hold the largest frame asked for.
            self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, height)
            self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, width)
            renderer = mujoco.Renderer(self.model, height=height, width=width)
            _register_exit_hook()
            high = self.quality == "high"
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = high
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = high
            self._renderers[shape] = renderer
        return renderer

    def render(self, data: mujoco.MjData, camera: str, shape: tuple[int, int]) -> np.ndarray:
        renderer = self._renderer(shape)
        renderer.update_scene(data, camera=camera)
        return renderer.render()

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()
