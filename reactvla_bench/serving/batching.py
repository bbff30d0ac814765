"""Gathering the ``infer`` requests of many clients into one forward pass.

Each connection's thread hands its request to the ``Batcher`` and waits. One batching thread
takes the oldest request, waits up to ``max_wait_s`` (from that request's arrival) for more,
and stops waiting early once ``max_batch`` requests are in or every connected client has one
in (none could come before a reply goes out). With ``max_wait_s=None`` it waits for that
alone: the passes are then whole however slow a client is (``run --batch-episodes``'s
slots, whose passes must not depend on the machine's load). The batch then goes to the policy's
``infer_batch`` (policies/base.py), which keeps each client's own episode state, so a reply
does not depend on which requests shared its batch.

Each request runs exactly once. ``infer_batch`` answers one entry a request, its chunk or the
exception that request alone raised, so a bad observation fails only its own client and its
neighbours are answered by the same pass. Nothing is retried: a retry would run again the
requests that had succeeded, and a stateful policy (one that counts its calls, keeps a
history, replays a demo) would then drift. An ``infer_batch`` that raises (or answers the
wrong number of rows) fails every request of that batch, each told the error, once; the
batching thread itself survives anything a policy raises.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

POKE = object()  # Batcher.poke's message: count the clients again

InferBatch = Callable[[Sequence[tuple[Any, dict]]], list]


@dataclass
class Request:
    session: Any
    obs: dict
    arrived: float
    done: threading.Event = field(default_factory=threading.Event)
    action: np.ndarray | None = None
    error: BaseException | None = None
    compute_s: float = 0.0  # the batch's forward pass
    queue_s: float = 0.0  # from arrival to the start of that pass
    batch_size: int = 0


@dataclass(frozen=True)
class Answer:
    action: np.ndarray
    compute_s: float
    queue_s: float
    batch_size: int


class Batcher:
    """``infer(session, obs)`` from any thread; the forward passes on one thread of its own.
    ``clients()`` says how many clients are connected (an early start once all have asked)."""

    def __init__(self, infer_batch: InferBatch, max_batch: int, max_wait_s: float | None,
                 clients: Callable[[], int] = lambda: 1 << 30):
        if max_batch < 1:
            raise ValueError(f"max_batch must be at least 1, got {max_batch}")
        if max_wait_s is not None and not max_wait_s >= 0:
            raise ValueError(f"max_wait must not be negative, got {max_wait_s}")
        self.infer_batch, self.max_batch, self.max_wait_s = infer_batch, max_batch, max_wait_s
        self.clients = clients
        self._queue: queue.SimpleQueue[Request | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._loop, name="batcher", daemon=True)
        self._thread.start()

    def infer(self, session: Any, obs: dict) -> Answer:
        request = Request(session, obs, time.perf_counter())
        self._queue.put(request)
        request.done.wait()
        error = request.error
        if error is not None:
            if not isinstance(error, Exception):  # e.g. SystemExit: still this request's fault
                raise RuntimeError(f"{type(error).__name__}: {error}") from error
            raise error
        return Answer(request.action, request.compute_s, request.queue_s, request.batch_size)

    def poke(self) -> None:
        """Have a batch that is waiting for more requests count its clients again (one
        has left: its pass need not wait for it)."""
        self._queue.put(POKE)

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=10)

    # ------------------------------------------------------------------- the batch thread

    def _loop(self) -> None:
        clock = time.perf_counter
        while True:
            first = self._queue.get()
            if first is None:
                return
            if first is POKE:
                continue
            batch = [first]
            # no deadline: until every client has asked (a client that leaves pokes)
            deadline = None if self.max_wait_s is None else first.arrived + self.max_wait_s
            stop = False
            while len(batch) < min(self.max_batch, max(self.clients(), 1)):
                try:
                    if deadline is None:
                        request = self._queue.get()
                    elif deadline > clock():
                        request = self._queue.get(timeout=max(deadline - clock(), 0.0))
                    else:
                        request = self._queue.get_nowait()
                except queue.Empty:
                    break
                if request is None:
                    stop = True
                    break
                if request is not POKE:
                    batch.append(request)
            self._run(batch)
            if stop:
                return

    def _run(self, batch: list[Request]) -> None:
        began = time.perf_counter()
        try:
            rows = list(self.infer_batch([(r.session, r.obs) for r in batch]))
            if len(rows) != len(batch):
                raise RuntimeError(f"infer_batch returned {len(rows)} chunks for "
                                   f"{len(batch)} requests")
        except BaseException as error:  # noqa: BLE001 - each request told once; none retried
            rows = [error] * len(batch)
        self._finish(batch, began, rows)

    @staticmethod
    def _finish(batch: list[Request], began: float, rows: list) -> None:
        """Each request its row: the chunk, or the exception (its own, or its pass's)."""
        compute = time.perf_counter() - began
        for request, row in zip(batch, rows, strict=True):
            request.compute_s, request.batch_size = compute, len(batch)
            request.queue_s = max(began - request.arrived, 0.0)
            if isinstance(row, BaseException):
                request.error = row
            else:
                request.action = row
            request.done.set()
