"""LIBERO's suites as Gymnasium environments (``LIBERO-Spatial-v0`` and the others).

LIBERO itself is an optional dependency (``pip install 'reactvla-bench[libero]'``); it is
imported when the first env is built, never at ``import reactvla_bench``.
"""

from ..headless import use_egl_when_headless

use_egl_when_headless()

from .env import CAMERAS, LiberoEnv, libero_image, libero_state, quat2axisangle  # noqa: E402
from .protocols import PROTOCOLS, SUITES, Protocol, get_protocol  # noqa: E402

__all__ = ["CAMERAS", "PROTOCOLS", "SUITES", "LiberoEnv", "Protocol", "get_protocol",
           "libero_image", "libero_state", "quat2axisangle"]
