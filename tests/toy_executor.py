"""An executor from another distribution (``tests/test_executors.py`` installs an entry
point for it): each chunk runs whole, then the robot holds for ``pause`` steps."""

from __future__ import annotations

from reactvla_bench.executors.chunking import HoldExecutor


class PauseExecutor(HoldExecutor):
    name = "pause"
    summary = "each chunk whole, then a pause"

    def __init__(self, pause: int = 1, **options):
        super().__init__(**options)
        self.pause = pause

    def reset(self):
        super().reset()
        self._resting = 0

    def wants(self, t, expected_delay):
        if super().wants(t, expected_delay):
            if self._resting < self.pause and self._chunk is not None:
                self._resting += 1
                return False
            self._resting = 0
            return True
        return False
