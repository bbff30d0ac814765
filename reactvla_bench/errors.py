"""The two errors the library raises for a run it cannot do (docs/architecture.md, "Errors").

Both name what is wrong in the library's own words (a setting's name, not a command-line
flag); the command line translates them into one line and exit status 2.
"""

from __future__ import annotations


class SettingError(ValueError):
    """A setting of a run has a value it cannot take.

    ``setting`` is the name of the setting (``episodes``, ``latency_ms``, ``task_ids`` ...),
    ``problem`` what is wrong with it; ``str()`` reads "episodes must be at least 1, got 0".
    """

    def __init__(self, setting: str, problem: str):
        super().__init__(f"{setting} {problem}")
        self.setting, self.problem = setting, problem

    def __reduce__(self):  # picklable across worker processes
        return type(self), (self.setting, self.problem)


class SetupError(Exception):
    """The env or the policy cannot be built from the configuration."""
