"""The ``remote`` policy: the client of ``reactvla-bench serve``."""

from .policy import RemotePolicy

__all__ = ["RemotePolicy"]
