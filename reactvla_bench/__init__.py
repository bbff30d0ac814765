"""reactvla-bench: Gymnasium environments, pluggable policies and an evaluation harness.

Importing the package registers its environments with Gymnasium, so
``gym.make("RoboIMI-PegSocket-v0")`` works after ``import reactvla_bench`` and
``gym.make("reactvla_bench:RoboIMI-PegSocket-v0")`` works with no import at all.
"""

from .envs.headless import use_egl_when_headless

use_egl_when_headless()

from .registry import register_envs  # noqa: E402 (after the GL choice)

__version__ = "0.1.0"

register_envs()
