"""Playing a plan's episodes in a pool of worker processes (one, for ``--workers 1``).

Each worker builds its own ``Player`` from the plan and takes ``Episode`` values from its
task queue; rows come back to this process, which alone writes the results file, each
worker's through a pipe of its own: a worker killed in the middle of a message (SIGKILL,
the OOM killer) then leaves a broken pipe that only it used, never a lock that the other
workers would wait on for ever, as a queue shared by every worker would. An episode's
result never depends on which worker played it.

The policy runs in a worker even with one worker, so that nothing it does ends the run: a
crash (a segfault, ``os._exit``) costs a crash row and a successor, and an episode that
overruns its time limit (``RunConfig.episode_time_limit``: a policy blocked in C code, an
env that hangs) has its worker killed by this process, which alone can stop it. Each
worker leads a process group of its own, with whatever the policy starts in it, and the
group is killed as a whole: when the run ends or is stopped, when its episode times out,
and (by a reaper process in the group) when the worker dies, with the parent or alone.
Only a policy registered in this process (``registry.register_policy``), which a worker
cannot know, plays here, with one worker, and without these protections.

Workers start from a fresh interpreter, never a fork of this process (``_context``): forked
by multiprocessing's fork server where there is one, which costs a run a few tenths of a
second, else spawned, which costs it an interpreter start and the imports.
"""

from __future__ import annotations

import ctypes
import dataclasses
import multiprocessing as mp
import multiprocessing.connection
import os
import pickle
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Container, Iterator
from typing import Any

from .build import Player
from .errors import SetupError
from .harness import EpisodeOutcome
from .plan import Plan, make_row
from .registry import silence_out_of_date_warnings
from .suites import Episode

PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone's: there is such a process
        pass
    return True


def _die_with_parent(parent: int) -> None:
    """End this worker when the run's process ``parent`` dies, however it dies (SIGKILL
    included): the kernel's parent-death signal on Linux, and a watchdog thread everywhere.
    The worker's own parent is the run's process (spawned) or the fork server, which exits
    once the run's process and every worker have closed its "alive" pipe: the worker closes
    its copy, so that the server ends with the run and the signal comes."""
    try:
        from multiprocessing import forkserver

        if forkserver._forkserver._forkserver_alive_fd is not None:  # noqa: SLF001
            os.close(forkserver._forkserver._forkserver_alive_fd)  # noqa: SLF001
            forkserver._forkserver._forkserver_alive_fd = None  # noqa: SLF001
            forkserver._forkserver._forkserver_address = None  # noqa: SLF001
    except (ImportError, AttributeError, OSError):
        pass
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):
            pass
    starter = os.getppid()

    def watch() -> None:
        while os.getppid() == starter and _exists(parent):
            time.sleep(1.0)
        os._exit(1)

    if not _exists(parent):  # it died before the signal was asked for
        os._exit(1)
    threading.Thread(target=watch, daemon=True, name="parent-watchdog").start()


# The reaper: a process in the worker's group that kills the group (itself included) once
# the worker has exited, however it did (with its parent, by a crash, at the end of the
# run), so that the policy's own processes do not outlive it. A process of its own, not a
# thread: a worker stuck in C code that holds the GIL, or SIGKILLed by the parent-death
# signal, runs no Python. Python without site (-I -S) starts in milliseconds; it waits on
# a pidfd (Linux 5.3+), else checks its parent five times a second.
_REAPER = """
import os, select, signal, sys, time
worker = int(sys.argv[1])
try:
    watch = os.pidfd_open(worker)
except (AttributeError, OSError):
    watch = None
if os.getppid() == worker:  # else the worker is gone already
    if watch is not None:
        select.select([watch], [], [])
    else:
        while os.getppid() == worker:
            time.sleep(0.2)
os.killpg(0, signal.SIGKILL)
"""
_reaper: subprocess.Popen | None = None  # kept: a Popen collected while running warns


def _lead_own_group() -> None:
    """Make this worker the leader of a new process group, which what the policy starts
    joins, with a reaper in it (``_REAPER``); the parent kills the group by the worker's
    id. Where there are no process groups (not POSIX) nothing changes."""
    global _reaper
    if not hasattr(os, "setpgid"):
        return
    os.setpgid(0, 0)
    _reaper = subprocess.Popen([sys.executable, "-I", "-S", "-c", _REAPER, str(os.getpid())],
                               stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, close_fds=True)


def _kill_group(process: Any) -> None:
    """SIGKILL to the process group the worker ``process`` leads: the worker, its reaper
    and whatever the policy started. The group keeps the worker's id while any of them
    lives, so the id names no other group (spawned, the worker is not reaped before
    this; from the fork server it is, and only an empty group's id could be handed out
    again); a worker that has not made its group yet (it is starting) is killed alone."""
    if hasattr(os, "killpg"):
        try:
            os.killpg(process.pid, signal.SIGKILL)
            return
        except ProcessLookupError:  # no such group yet
            pass
        except PermissionError:  # cannot be ours
            return
    process.kill()


def _stop(process: Any, grace_s: float = 0.0) -> None:
    """End the worker ``process``: wait up to ``grace_s`` for it to exit by itself, kill
    its process group (what is left of it), and reap it."""
    if grace_s:
        mp.connection.wait([process.sentinel], timeout=grace_s)
    _kill_group(process)
    process.join(timeout=10)


def _exited(process: Any) -> bool:
    """Whether the worker ``process`` has ended, without reaping it (as ``is_alive``
    would, freeing its id before its group is killed)."""
    return bool(mp.connection.wait([process.sentinel], timeout=0))


def _failure(error: BaseException) -> str:
    return str(error) if isinstance(error, SetupError) else f"{type(error).__name__}: {error}"


def _worker(plan: Plan, tasks: mp.Queue, results: Any, worker_id: int,
            parent: int, environ: dict[str, str]) -> None:
    """Plays the episodes of ``tasks`` until ``None``; every message goes to ``results``,
    the sending end of this worker's own pipe. ``environ``: the run's environment now (a
    fork server's is that of the moment it started)."""
    _die_with_parent(parent)
    if environ != os.environ:
        os.environ.clear()
        os.environ.update(environ)
    _lead_own_group()
    silence_out_of_date_warnings()  # as the CLI that started this worker does
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if plan.config.workers > 1:
        # Share the cores: W workers each running a multi-threaded policy on every core
        # would oversubscribe the machine and slow all of them. Read when the policy
        # imports torch. One worker keeps the libraries' own defaults.
        os.environ.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1)
                                                         // plan.config.workers)))
    slots = None
    try:
        player = Player(plan)
        if plan.config.batch_episodes > 1:  # several episodes at once (lockstep.py)
            from .lockstep import slot_players

            slots = slot_players(player, plan.config.batch_episodes)
    except BaseException as error:  # noqa: BLE001 - SystemExit too; Ctrl-C is ignored here
        results.send(("fatal", worker_id, _failure(error)))
        return
    results.send(("ready", worker_id, None))
    try:
        if slots is not None:
            from .lockstep import play_lockstep

            sending = threading.Lock()

            def send(tag: int, row: dict[str, Any]) -> None:
                with sending:
                    results.send(("row", worker_id, (tag, row)))

            play_lockstep(slots, tasks.get, send,
                          lambda episode, error: crash_row(plan, episode, error))
            return
        # each task is (tag, episode), its row sent back as (tag, row)
        while (item := tasks.get()) is not None:
            tag, episode = item
            try:
                row = player.play(episode)
            except KeyboardInterrupt:  # raised by the policy itself: the worker ends
                raise
            except BaseException as error:  # noqa: BLE001 - a harness fault: this episode
                row = crash_row(plan, episode, f"the worker failed: {type(error).__name__}: "
                                               f"{error}")
            results.send(("row", worker_id, (tag, row)))
    finally:
        player.close()
        results.send(("exit", worker_id, None))


def crash_row(plan: Plan, episode: Episode, error: str) -> dict[str, Any]:
    """The row of an episode whose worker died while playing it."""
    return make_row(plan, episode, EpisodeOutcome(error=error), None)


def take_next(pending: deque, owner: dict[str, Any], player: Any,
              players: Container) -> Episode | None:
    """The next episode for ``player`` (a worker, an actor), taken from ``pending``: the next
    of the sequence it plays, else the first one no other live player's sequence holds;
    ``owner`` maps each sequence to its player."""
    for index, episode in enumerate(pending):
        holder = owner.get(episode.sequence) if episode.sequence is not None else None
        if holder is None or holder == player or holder not in players:
            if episode.sequence is not None:
                owner[episode.sequence] = player
            del pending[index]
            return episode
        # another player's sequence: it stays queued for that player
    return None


def drop_sequence(plan: Plan, episode: Episode, pending: deque,
                  lost_with: str) -> Iterator[dict[str, Any]]:
    """Crash rows for the rest of ``episode``'s sequence, whose stream was lost with it
    (``--retry-errors`` plays the whole sequence again)."""
    if episode.sequence is None:
        return
    for later in [e for e in pending if e.sequence == episode.sequence]:
        pending.remove(later)
        yield crash_row(plan, later, f"an earlier episode of its sequence was lost with "
                                     f"{lost_with}")


def _context() -> Any:
    """How workers start: forked from multiprocessing's fork server where there is one,
    else spawned. A worker must start from a fresh interpreter, not a fork of the run's
    process (MuJoCo's EGL contexts, CUDA, threads cannot cross a fork); the fork server is
    one, started once per run's process, that has imported this module (numpy, gymnasium,
    the harness) and nothing that opens a device, and forks a worker in milliseconds where
    spawning one costs an interpreter and its imports (about a second, paid by every run
    since one worker is a process too)."""
    global _preloaded
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    context = mp.get_context("forkserver")
    if not _preloaded:  # the main script (as multiprocessing does by default), and this
        context.set_forkserver_preload(["__main__", __name__])
        _preloaded = True
    return context


_preloaded = False


MAX_EARLY_DEATHS = 3  # workers that die before they are ready, before the run gives up
POLL_S = 0.5  # how often the pool looks for a worker that died with its pipe held open


def timeout_error(limit_s: float) -> str:
    """The error of an episode stopped at its time limit."""
    return (f"timed out: the episode did not end within {limit_s:g} s of wall clock "
            "(--episode-timeout); its worker was stopped")


def _play_in_workers(plan: Plan, episodes: list[Episode],
                     on_ready: Callable[[], None]) -> Iterator[dict[str, Any]]:
    """The pool: this process hands each worker one episode at a time (``--batch-episodes
    N``: up to N), so it always knows what a worker is playing, and since when. A worker
    that dies, or whose episode outlives its time limit (it is killed, with its process
    group), gets a successor for the episodes still to play; the episode it was playing
    gets a crash row, or, where it was playing several, each of them is played again
    alone (``suspects``). The episodes of a sequence all go to the worker that took its
    first, in order."""
    context = _context()
    pending = deque(episodes)
    workers: dict[int, tuple[Any, Any, Any]] = {}  # id -> (process, task queue, its pipe)
    queues: list[Any] = []
    capacity = plan.config.batch_episodes  # episodes a worker plays at once
    in_flight: dict[int, dict[int, Episode]] = {}  # id -> {tag: episode}
    # (id, tag) -> (time.monotonic() due, limit s)
    deadlines: dict[tuple[int, int], tuple[float, float]] = {}
    tags = iter(range(1 << 62))
    # episodes in flight beside others when their worker died or overran (lockstep): which
    # of them was at fault is unknown, so each is played again alone, and the one that
    # fails alone gets the row (no innocent row depends on its neighbours)
    suspects: deque[Episode] = deque()
    alone: set[tuple[int, int]] = set()  # (id, tag) of a suspect in flight
    ready: set[int] = set()
    announced = False
    early_deaths = 0

    def spawn() -> None:
        worker_id = len(queues)
        tasks = context.Queue()
        queues.append(tasks)
        reader, writer = context.Pipe(duplex=False)
        process = context.Process(target=_worker,
                                  args=(plan, tasks, writer, worker_id, os.getpid(),
                                        dict(os.environ)),
                                  daemon=True)
        process.start()
        writer.close()  # the worker holds the only sending end: its death is an EOF here
        workers[worker_id] = (process, tasks, reader)

    owner: dict[str, int] = {}  # sequence -> the worker that plays it (episodes in order)

    def dispatch(worker_id: int) -> None:
        tasks = workers[worker_id][1]
        playing = in_flight.setdefault(worker_id, {})

        def send(episode: Episode) -> int:
            tag = next(tags)
            playing[tag] = episode
            limit = plan.config.episode_time_limit(episode.step_limit)
            if limit is not None:
                deadlines[worker_id, tag] = (time.monotonic() + limit, limit)
            tasks.put((tag, episode))
            return tag

        if any((worker_id, tag) in alone for tag in playing):
            return  # a suspect plays alone
        if suspects and not playing:
            alone.add((worker_id, send(suspects.popleft())))
            return
        while len(playing) < capacity:
            episode = take_next(pending, owner, worker_id, workers)
            if episode is None:
                if not playing and not suspects:  # nothing left, or only other workers'
                    tasks.put(None)  # sequences: it closes and says goodbye
                return
            send(episode)

    def bury(worker: int, why: str = "", culprit: int | None = None
             ) -> Iterator[dict[str, Any]]:
        """A worker gone without saying goodbye, or stopped here (``why``: its episode's
        error): its process group killed, a crash row for what it was playing (and the rest
        of that sequence), and a successor while episodes remain; several in flight are
        played again alone instead. ``culprit``: the tag of the episode whose time limit
        passed."""
        nonlocal early_deaths
        process, _, reader = workers.pop(worker)
        _stop(process)
        reader.close()
        playing = in_flight.pop(worker, {})
        for tag in playing:
            deadlines.pop((worker, tag), None)
            alone.discard((worker, tag))
        if len(playing) > 1:
            # several at once (lockstep): a neighbour's hang stalls every slot's passes and
            # a crash takes them all, so which one failed is unknown: each is played again
            # alone (no sequences here: check_lockstep refuses them)
            suspects.extend(playing.values())
            playing = {}
        elif culprit is not None and culprit not in playing:
            playing = {}
        for episode in playing.values():
            yield crash_row(plan, episode, why or f"worker process died (exit code "
                                                  f"{process.exitcode})")
            yield from drop_sequence(plan, episode, pending, "its worker")
        if not playing and not suspects and culprit is None and worker not in ready:
            early_deaths += 1
            if early_deaths >= MAX_EARLY_DEATHS:
                raise SetupError(f"worker processes die before they are ready "
                                 f"(exit code {process.exitcode}; a script that starts a "
                                 f"run must do so under if __name__ == '__main__':, as "
                                 f"multiprocessing's workers import it)") from None
        if (pending or suspects) and len(workers) < plan.config.workers:
            spawn()

    def receive(worker: int, pipe: Any) -> Iterator[dict[str, Any]]:
        """One message of ``worker``'s: its rows yielded; returns whether the worker is
        still there to read from."""
        nonlocal announced
        try:
            kind, _, payload = pipe.recv()
        except (EOFError, OSError, pickle.UnpicklingError):
            yield from bury(worker)  # died, perhaps in the middle of a message
            return False
        if kind == "fatal":
            raise SetupError(payload)
        if kind == "ready":
            ready.add(worker)
            if not announced:
                on_ready()
                announced = True
            dispatch(worker)
        elif kind == "row":
            tag, row = payload
            in_flight.get(worker, {}).pop(tag, None)
            deadlines.pop((worker, tag), None)
            alone.discard((worker, tag))
            yield row
            dispatch(worker)
        elif kind == "exit" and in_flight.get(worker):  # the policy ended the worker
            yield from bury(worker, "the worker ended in the middle of the episode")
        elif kind == "exit":
            process, _, reader = workers.pop(worker)
            _stop(process, grace_s=10)
            reader.close()
        return worker in workers

    for _ in range(min(plan.config.workers, len(episodes))):
        spawn()
    try:
        while workers:
            by_pipe = {entry[2]: worker for worker, entry in workers.items()}
            now = time.monotonic()
            wait_s = min([POLL_S] + [due - now for due, _ in deadlines.values()])
            arrived = mp.connection.wait(list(by_pipe), timeout=max(0.0, wait_s))
            if not arrived:  # a worker that died without closing its pipe yet
                for worker, (process, _, _) in list(workers.items()):
                    if _exited(process):
                        yield from bury(worker)
            for pipe in arrived:
                worker = by_pipe[pipe]
                # every message the pipe holds (a worker of N slots may have sent several
                # rows), before the deadlines below: a row sent in time is never lost
                while worker in workers:
                    if not (yield from receive(worker, pipe)) or not pipe.poll():
                        break
            # after the rows that came in time: the episodes that did not
            now = time.monotonic()
            for (worker, tag), (due, limit) in list(deadlines.items()):
                if now >= due and worker in workers:
                    yield from bury(worker, timeout_error(limit), culprit=tag)
    finally:
        for process, _, reader in workers.values():
            _stop(process)
            reader.close()
        # Episodes never taken stay buffered in a task queue; without this the parent
        # would wait at exit for a pipe no worker reads any more (a long run interrupted).
        for channel in queues:
            channel.cancel_join_thread()


def registered_here(plan: Plan) -> bool:
    """Whether the run's policy is a registration of this process (``register_policy``),
    which a spawned worker would not find."""
    from .registry import _runtime_policies

    return plan.policy_server is None and plan.config.policy in _runtime_policies


def _play_here(plan: Plan, episodes: list[Episode],
               on_ready: Callable[[], None]) -> Iterator[dict[str, Any]]:
    """The episodes played in this process, by one ``Player``: a fault is still a row, but
    a crash ends the run and no time limit applies."""
    player = Player(plan)
    on_ready()
    try:
        for episode in episodes:
            try:
                row = player.play(episode)
            except KeyboardInterrupt:
                raise
            except BaseException as error:  # noqa: BLE001 - a harness fault: this episode
                row = crash_row(plan, episode, f"the harness failed: "
                                               f"{type(error).__name__}: {error}")
            yield row
    finally:
        player.close()


def play(plan: Plan, episodes: list[Episode],
         on_ready: Callable[[], None] = lambda: None) -> Iterator[dict[str, Any]]:
    """Rows of the given episodes, in the order they finish. ``on_ready`` is called once the
    env and policy are built (in the first worker), before any episode is played."""
    if not episodes:
        on_ready()
        return
    if plan.config.batch_episodes > 1 and registered_here(plan):
        raise SetupError(f"--batch-episodes: policy {plan.config.policy!r} is registered in "
                         "this process, where episodes play one at a time")
    if plan.config.shared_policy and plan.policy_server is None:
        from .serving.shared import shared_policy

        with shared_policy(plan.config) as served:
            yield from play(dataclasses.replace(plan, policy_server=(served.url, served.token)),
                            episodes, on_ready)
        return
    if plan.config.workers == 1 and registered_here(plan):
        yield from _play_here(plan, episodes, on_ready)
    else:
        yield from _play_in_workers(plan, episodes, on_ready)
