"""LIBERO's suites as Gymnasium environments (``LIBERO-Spatial-v0`` and the others).

LIBERO itself is an optional dependency (``pip install -e '.[libero]'``); it is imported
when the first env is built, never at ``import reactvla_bench``. The env module is imported
on first use of its names, so that loading the suite (``suite.py``) stays cheap.
"""

from ..headless import use_egl_when_headless

use_egl_when_headless()

from .protocols import PROTOCOLS, SUITES, Protocol, get_protocol  # noqa: E402

_ENV_NAMES = ("CAMERAS", "LiberoEnv", "libero_image", "libero_state", "quat2axisangle")
__all__ = ["PROTOCOLS", "SUITES", "Protocol", "get_protocol", *_ENV_NAMES]


def __getattr__(name: str):
    if name in _ENV_NAMES:
        from . import env

        return getattr(env, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
