"""Playing a plan's episodes: in this process, or in a pool of spawned worker processes.

Each worker builds its own ``Player`` from the plan and takes ``Episode`` values from a
shared queue; rows come back to this process, which alone writes the results file. An
episode's result never depends on which worker played it.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import queue as queue_module
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from .build import Player
from .errors import SetupError
from .harness import EpisodeOutcome
from .plan import Plan, make_row
from .suites import Episode

PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _die_with_parent(parent: int) -> None:
    """End this worker when the parent process dies, however it dies (SIGKILL included):
    the kernel's parent-death signal on Linux, and a watchdog thread everywhere."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):
            pass

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    if os.getppid() != parent:  # it died before the signal was asked for
        os._exit(1)
    threading.Thread(target=watch, daemon=True, name="parent-watchdog").start()


def _worker(plan: Plan, tasks: mp.Queue, results: mp.Queue, worker_id: int,
            parent: int) -> None:
    _die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # Share the cores: W workers each running a multi-threaded policy on every core would
    # oversubscribe the machine and slow all of them. Read when the policy imports torch.
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1)
                                                     // plan.config.workers)))
    try:
        player = Player(plan)
    except Exception as error:  # noqa: BLE001
        results.put(("fatal", worker_id, str(error)))
        return
    results.put(("ready", worker_id, None))
    try:
        while (episode := tasks.get()) is not None:
            results.put(("start", worker_id, episode))
            try:
                row = player.play(episode)
            except Exception as error:  # noqa: BLE001 - a harness fault: this episode only
                row = crash_row(plan, episode, f"the worker failed: {type(error).__name__}: "
                                               f"{error}")
            results.put(("row", worker_id, row))
    finally:
        player.close()
        results.put(("exit", worker_id, None))


def crash_row(plan: Plan, episode: Episode, error: str) -> dict[str, Any]:
    """The row of an episode whose worker died while playing it."""
    return make_row(plan, episode, EpisodeOutcome(error=error), None)


def _play_in_workers(plan: Plan, episodes: list[Episode],
                     on_ready: Callable[[], None]) -> Iterator[dict[str, Any]]:
    context = mp.get_context("spawn")  # MuJoCo's EGL contexts cannot cross a fork
    tasks, results = context.Queue(), context.Queue()
    for episode in episodes:
        tasks.put(episode)
    count = min(plan.config.workers, len(episodes))
    for _ in range(count):
        tasks.put(None)
    processes = [context.Process(target=_worker, args=(plan, tasks, results, i, os.getpid()),
                                 daemon=True) for i in range(count)]
    for process in processes:
        process.start()
    in_flight: dict[int, Episode] = {}
    alive = set(range(count))
    ready = False
    try:
        while alive:
            try:
                kind, worker, payload = results.get(timeout=1.0)
            except queue_module.Empty:
                for worker in list(alive):
                    if not processes[worker].is_alive():  # died without saying goodbye
                        alive.discard(worker)
                        if worker in in_flight:
                            yield crash_row(plan, in_flight.pop(worker),
                                            f"worker process died (exit code "
                                            f"{processes[worker].exitcode})")
                continue
            if kind == "fatal":
                raise SetupError(payload)
            if kind == "ready":
                if not ready:
                    on_ready()
                ready = True
            elif kind == "start":
                in_flight[worker] = payload
            elif kind == "row":
                in_flight.pop(worker, None)
                yield payload
            elif kind == "exit":
                alive.discard(worker)
                if worker in in_flight:  # it left with an episode unfinished
                    yield crash_row(plan, in_flight.pop(worker), "the worker exited while "
                                                                 "playing this episode")
    finally:
        for process in processes:
            # A worker that said goodbye is still flushing its queue and exiting: killing it
            # now would leak its semaphores (and the resource tracker would say so).
            if not alive:
                process.join(timeout=10)
            if process.is_alive():
                process.terminate()
            process.join(timeout=10)
        # Episodes never taken stay buffered in the task queue; without this the parent
        # would wait at exit for a pipe no worker reads any more (a long run interrupted).
        tasks.cancel_join_thread()
        results.cancel_join_thread()


def play(plan: Plan, episodes: list[Episode],
         on_ready: Callable[[], None] = lambda: None) -> Iterator[dict[str, Any]]:
    """Rows of the given episodes, in the order they finish. ``on_ready`` is called once the
    env and policy are built (in the first worker), before any episode is played."""
    if not episodes:
        on_ready()
        return
    if plan.config.workers == 1:
        player = Player(plan)
        on_ready()
        try:
            for episode in episodes:
                try:
                    row = player.play(episode)
                except Exception as error:  # noqa: BLE001 - a harness fault: this episode
                    row = crash_row(plan, episode, f"the harness failed: "
                                                   f"{type(error).__name__}: {error}")
                yield row
        finally:
            player.close()
    else:
        yield from _play_in_workers(plan, episodes, on_ready)
