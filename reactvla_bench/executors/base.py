"""The executor contract: how the chunks a policy returns become one command per control
step while the simulation runs on (docs/architecture.md, "Latency and execution").

The harness owns time. At control step ``t``, when no call is in flight, it asks the
executor whether to start one (``wants``); if so it calls the policy through the executor
(``infer``), gets the call's delay ``d`` from the latency model and hands the chunk back
(``receive``): it was computed from the observation of step ``t`` (its action ``j`` is meant
for step ``t + j``) and is ready at step ``t + d``, before that step's command is chosen.
Then, every step, ``action(t)`` is the command; ``None`` sends the suite's hold action.
A chunk that is ready at ``t`` reaches the executor (``accept``) before ``wants(t)`` and
``action(t)`` are answered.
Only one call is in flight at a time, as on a robot with one accelerator.

An executor is a class whose keyword arguments are its options; ``reset`` is called before
each episode. Executors register under the entry-point group ``reactvla_bench.executors``
(``reactvla_bench/executors/__init__.py``), as policies do.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np


class Executor:
    """Base of the executors: options, the chunk in flight and the refusal of policies
    that lack what the executor needs."""

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""  # one line for ``reactvla-bench list``
    # False for ``sync`` alone: the simulation waits for the policy (no latency applies)
    simulated: ClassVar[bool] = True
    # the policy trait (policies/base.py TRAITS) the executor calls besides ``infer``
    # (rtc: "infer_guided")
    needs: ClassVar[str | None] = None

    def __init__(self, **options: Any):
        if options:
            raise TypeError(f"executor {self.name!r} takes no option "
                            f"{', '.join(sorted(options))}")

    def check_policy(self, traits: Any, policy_name: str) -> None:
        """ValueError, one line, when the policy of ``traits`` (``traits_of``) cannot be
        run by this executor."""
        if self.needs and getattr(traits, self.needs, None) is None:
            raise ValueError(
                f"executor {self.name!r} needs a policy with {self.needs}() (one that "
                f"generates its chunks by flow or diffusion: reactvla, diffusion); "
                f"{policy_name!r} has none")

    def reset(self) -> None:
        self._pending: tuple[int, int, np.ndarray] | None = None  # (ready at, origin, chunk)

    # The three calls of the loop; see the module's docstring.
    def wants(self, t: int, expected_delay: int) -> bool:
        raise NotImplementedError

    def infer(self, policy: Any, obs: dict, t: int, expected_delay: int) -> Any:
        return policy.infer(obs)

    def receive(self, chunk: np.ndarray, t: int, delay: int) -> None:
        self._pending = (t + delay, t, chunk)

    def action(self, t: int) -> np.ndarray | None:
        raise NotImplementedError

    def settle(self, t: int) -> None:
        """Take the pending chunk once step ``t`` reaches its ready step (``accept``);
        ``wants`` and ``action`` call this first, so a chunk ready at ``t`` counts at
        ``t`` for both."""
        pending = self._pending
        if pending is not None and t >= pending[0]:
            self._pending = None
            self.accept(pending[1], pending[2], t)

    def accept(self, origin: int, chunk: np.ndarray, t: int) -> None:
        """A chunk computed at step ``origin`` is ready, at step ``t``."""
        raise NotImplementedError
