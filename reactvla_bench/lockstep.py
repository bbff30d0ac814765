"""``run --batch-episodes N``: a worker plays N episodes at once, and their policy calls that
come together are answered by one forward pass.

A small model on a CPU spends most of a call in per-operation overhead, not arithmetic
(ReactVLA's state model: 51 ms for one real-time-chunking call, 10 ms a row in a pass of 16;
``benchmarks/batch_episodes.py``), so a sweep of hundreds of episodes is bound by how
many passes it makes. Here each of the worker's N slots plays its own episodes, as a worker
does, on a thread of its own, with an env and an executor of its own and a session of the
one loaded policy (``fork``); the slots' ``infer``, ``infer_guided`` and ``infer_samples``
requests go to one ``Batcher`` (serving/batching.py), whose thread alone runs the model: a
pass starts once every slot that is playing has asked, however long that takes (a slot
that is playing always asks again or ends its episode, and one that hangs is stopped by
its episode's time limit, below), the requests of a kind in one pass (``infer_batch``,
``infer_guided_batch``), each row the answer its own call would get, or its own exception.

What a row depends on. The policy's ``batch_rows`` is set to N, so every pass has the
same number of rows whichever requests meet in it (common/policy.py ``pass_rows``): an
episode's row is then the row the same policy gives in-process with ``--policy-kwargs
batch_rows=N``, bit for bit, on any worker, in any slot (tests/test_batch_episodes.py).
Rows are keyed as the policy's own (its name, checkpoint and settings), as those of
``--shared-policy``, and say how many requests shared each pass (``server_batch_mean``).

What it does not allow. A call's wall time is that of a shared pass, not the policy's, so
latency models that read it (``measured``, ``scale``) are refused; the simulated timing's
fixed delays (``ms:``, ``steps:``, profiles) and sync timing are what it is for. Episodes
of a sequence (one random stream) are played in order by one player, not at once.
A fault stays an episode's own (its row holds the error, a ``SystemExit`` or a
KeyboardInterrupt the policy raises included); the time limit applies to each episode. A
worker that dies, or whose episode overruns its limit, while it plays several is stopped,
and each of them is played again alone by a successor (workers.py, ``suspects``): a hang in
a shared pass stalls every slot and a crash takes them all, so only an episode that fails
alone gets the row.
"""

from __future__ import annotations

import copy
import dataclasses
import threading
from collections.abc import Callable
from typing import Any

from .errors import SetupError
from .policies.base import Guide
from .serving.batching import Batcher

# How long a pass waits for the slots still playing to ask, after the first request: until
# they all have (None), so that every pass is whole whatever the machine's load (a deadline
# let a slot descheduled for longer than it miss passes: the rows stayed the same, the
# batching did not). A slot that hangs stalls the others until its episode's time limit,
# and then each of them is played again alone (workers.py, ``suspects``).
WAIT_S = None


def check_lockstep(config: Any, episodes: list) -> None:
    """SetupError, one line, where ``--batch-episodes`` cannot apply to a run."""
    n = config.batch_episodes
    if n == 1:
        return
    model = config.timing.latency_model
    if model is not None and not model.deterministic:
        raise SetupError(f"--batch-episodes {n}: the {model.spec} latency model reads the "
                         "wall time of each call, which a shared pass does not give; use "
                         "fixed delays (--latency steps:D or ms:L) or sync timing")
    if config.shared_policy:
        raise SetupError("--batch-episodes and --shared-policy both batch the policy's "
                         "calls; give one")
    if config.backend != "local":
        raise SetupError(f"--batch-episodes applies to the local backend, not {config.backend}")
    if any(episode.sequence is not None for episode in episodes):
        raise SetupError(f"--batch-episodes {n}: this suite's episodes share one random "
                         "stream (sequences) and are played in order; use --batch-episodes 1")


class Lockstep:
    """The worker's policy, shared by its slots through one batching thread."""

    def __init__(self, policy: Any, traits: Any, slots: int, given: dict[str, Any]):
        if traits.fork is None:
            raise SetupError("--batch-episodes needs a policy with fork() (the learned "
                             "policies: reactvla, act, diffusion, lerobot)")
        if hasattr(policy, "batch_rows"):
            if "batch_rows" not in given:
                policy.batch_rows = slots  # every pass of one shape, whoever meets in it
            elif not given["batch_rows"] or given["batch_rows"] < slots:
                # passes of fewer rows than could meet in one: its shape, and so its
                # rounding, would depend on who met in it
                raise SetupError(f"--batch-episodes {slots} with --policy-kwargs batch_rows="
                                 f"{given['batch_rows']}: batch_rows must be at least "
                                 f"{slots} (or left out: it is then {slots})")
        self.policy, self.traits = policy, traits
        self._playing = 0
        self._lock = threading.Lock()
        self.batcher = Batcher(self._answer, max_batch=slots, max_wait_s=WAIT_S,
                               clients=lambda: self._playing)

    def begin(self) -> None:
        with self._lock:
            self._playing += 1

    def end(self) -> None:
        with self._lock:
            self._playing -= 1
        self.batcher.poke()  # a pass waiting for this slot goes now

    def _answer(self, requests: list) -> list:
        """One entry per (session, (kind, arguments)) request: the kinds' passes in turn, a
        pass that raises failing its own kind's requests alone."""
        rows: list = [None] * len(requests)
        kinds: dict[str, list[int]] = {}
        for i, (_, (kind, _)) in enumerate(requests):
            kinds.setdefault(kind, []).append(i)
        for kind, members in kinds.items():
            asked = [(requests[i][0], *requests[i][1][1]) for i in members]
            try:
                if kind == "infer":
                    answers = list(self.traits.infer_batch(asked))
                elif kind == "guided":
                    answers = list(self.traits.infer_guided_batch(asked))
                else:  # infer_samples: one pass of n rows each already
                    answers = [each(lambda s=s, a=a: s.infer_samples(*a)) for s, *a in asked]
                if len(answers) != len(members):
                    raise RuntimeError(f"{len(answers)} answers for {len(members)} requests")
            except BaseException as error:  # noqa: BLE001 - this kind's pass: its requests
                answers = [error] * len(members)  # fail (a SystemExit too: no Ctrl-C here)
            for i, answer in zip(members, answers, strict=True):
                rows[i] = answer
        return rows

    def close(self) -> None:
        self.batcher.close()


def each(call: Callable[[], Any]) -> Any:
    try:
        return call()
    except BaseException as error:  # noqa: BLE001 - this request's own (on the batching
        return error  # thread, where no Ctrl-C arrives: a KeyboardInterrupt is raised code)


class LockstepSession:
    """What a slot's harness plays with: a fork of the worker's policy, its calls sent to
    the ``Lockstep``; ``last_*`` say how the last one was served."""

    def __init__(self, lockstep: Lockstep, session: Any, traits: Any):
        self._lockstep, self._session = lockstep, session
        self.last_compute_s: float | None = None
        self.last_batch_size: int | None = None
        self.last_queue_s: float | None = None
        if traits.infer_guided is not None:
            self.infer_guided = self._guided
        if traits.infer_samples is not None:
            self.infer_samples = self._samples

    def reset(self, task: Any) -> None:
        self._session.reset(task)

    def observe(self, obs: dict) -> None:
        self._session.observe(obs)

    def _ask(self, kind: str, arguments: tuple) -> Any:
        answer = self._lockstep.batcher.infer(self._session, (kind, arguments))
        self.last_compute_s, self.last_queue_s = answer.compute_s, answer.queue_s
        self.last_batch_size = answer.batch_size
        return answer.action

    def infer(self, obs: dict) -> Any:
        return self._ask("infer", (obs,))

    def _guided(self, obs: dict, prefix: Any, weights: Any, max_guidance: float,
                guidance: str = "capped") -> Any:
        return self._ask("guided", (obs, Guide(prefix, weights, max_guidance, guidance)))

    def _samples(self, obs: dict, n: int, weak: bool = False) -> Any:
        return self._ask("samples", (obs, n, weak))


def slot_players(player: Any, slots: int) -> tuple[Lockstep, list[Any]]:
    """``slots`` players made from ``player`` (built, its policy loaded), each with an env,
    an executor and a session of its own, the policy shared."""
    lockstep = Lockstep(player.policy, player.traits, slots, player.plan.config.policy_kwargs)
    made = []
    for _ in range(slots):
        slot = copy.copy(player)
        session = player.traits.fork()
        proxy = LockstepSession(lockstep, session, player.traits)
        slot.policy = proxy
        slot.traits = dataclasses.replace(
            player.traits, observe=session.observe if player.traits.observe else None,
            infer_guided=getattr(proxy, "infer_guided", None),
            infer_samples=getattr(proxy, "infer_samples", None),
            served=True, batched=True, close=None)
        slot.executor = player.plan.config.timing.executor_spec.build()
        slot.env, slot._env_key = None, ""  # an env of its own (the player's is its own)
        made.append(slot)
    return lockstep, made


def play_lockstep(prepared: tuple[Lockstep, list[Any]], take: Callable[[], Any],
                  send: Callable[[Any, dict], None],
                  crash_row: Callable[[Any, str], dict]) -> None:
    """Play what ``take()`` gives ((tag, episode), or None: no more) on the slots of
    ``prepared`` (``slot_players``) at once, ``send(tag, row)`` for each episode as it ends
    (from the slot's thread); returns once every slot is done. The player's own env is
    closed by its ``close``."""
    lockstep, made = prepared
    lock = threading.Lock()
    done = [False]

    def next_item() -> Any:
        with lock:
            if done[0]:
                return None
            item = take()
            if item is None:
                done[0] = True
            return item

    def play(slot: Any) -> None:
        while (item := next_item()) is not None:
            tag, episode = item
            lockstep.begin()
            try:
                row = slot.play(episode)
            except BaseException as error:  # noqa: BLE001 - a harness fault: this episode
                # (on a slot's thread no Ctrl-C arrives: signals go to the main thread, so a
                # KeyboardInterrupt here is one the policy or the env raised itself)
                row = crash_row(episode, f"the worker failed: {type(error).__name__}: "
                                         f"{error}")
            finally:
                lockstep.end()
            send(tag, row)

    threads = [threading.Thread(target=play, args=(slot,), name=f"slot-{i}", daemon=True)
               for i, slot in enumerate(made)]
    try:
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    finally:
        lockstep.close()
        for slot in made:
            slot._close_env()
