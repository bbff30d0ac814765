"""Policies that misbehave on purpose, or slowly, for the harness tests.

Importable as ``harness_policies:Name`` (the tests put this folder on the path of the CLI
subprocesses and of the worker processes).
"""

from __future__ import annotations

import time

import numpy as np

from reactvla_bench.policies.simple import HoldPolicy, ScriptedPolicy


class RaisingPolicy(HoldPolicy):
    """Raises on the 5th call of episodes with an odd seed."""

    def reset(self, task):
        super().reset(task)
        self.calls, self.odd = 0, task.seed % 2 == 1

    def infer(self, obs):
        self.calls += 1
        if self.odd and self.calls == 5:
            raise RuntimeError("boom")
        return super().infer(obs)


class NaNPolicy(HoldPolicy):
    def infer(self, obs):
        action = super().infer(obs)
        action[0, 3] = np.nan
        return action


class WrongShapePolicy(HoldPolicy):
    def infer(self, obs):
        return np.zeros((1, 3), dtype=np.float32)


class ResetRaisingPolicy(HoldPolicy):
    def reset(self, task):
        raise ValueError("cannot start")


class ObserveRaisingPolicy(HoldPolicy):
    """Has an observation history, and fails on the 10th observation of odd seeds."""

    def reset(self, task):
        super().reset(task)
        self.seen, self.odd = 0, task.seed % 2 == 1

    def observe(self, obs):
        self.seen += 1
        if self.odd and self.seen == 10:
            raise KeyError("state")


class SleepyScripted(ScriptedPolicy):
    """The scripted expert, made artificially slow: every call sleeps ``delay_ms``."""

    def __init__(self, checkpoint=None, chunk: int = 1, delay_ms: float = 0.0):
        super().__init__(checkpoint, chunk=chunk)
        self.delay_s = delay_ms / 1000.0

    def infer(self, obs):
        time.sleep(self.delay_s)
        return super().infer(obs)


class DyingPolicy(HoldPolicy):
    """Holds, until its ``die_at``-th call kills the whole process, as a crashed policy
    server would die (SIGKILL: no goodbye, no cleanup)."""

    def __init__(self, checkpoint=None, die_at: int = 30):
        super().__init__(checkpoint)
        self.die_at, self.calls = die_at, 0

    def infer(self, obs):
        self.calls += 1
        if self.calls == self.die_at:
            import os
            import signal

            os.kill(os.getpid(), signal.SIGKILL)
        return super().infer(obs)


class LookingPolicy(HoldPolicy):
    """Acts on the images and on an observation history: the hold command, nudged by the
    mean of the top camera and the number of observations seen (a deterministic function of
    everything the remote transport carries)."""

    required_obs = ("images", "state")

    def reset(self, task):
        super().reset(task)
        self.seen = 0

    def observe(self, obs):
        self.seen += 1

    def infer(self, obs):
        action = super().infer(obs)
        nudge = 1e-3 * float(obs["images"]["top"].mean()) / 255.0 + 1e-4 * (self.seen % 7)
        action[0, :7] += nudge
        return np.clip(action, self._space.low, self._space.high)


class NudgeThenWait:
    """Commands one large move, then only thinks: each later call returns a chunk of one
    "stay" action. Every observation and call is logged as a JSON line to ``log``.

    On a delta env (the state is not the action layout: LIBERO) the move is a delta of
    ``size`` along x, the gripper open; on a joint-target env (RoboIMI) it is the current
    joints with ``size`` rad added to every arm joint, commanded ``repeat`` times so that the
    arm has arrived before the next call. ``events`` keeps the log in memory too.
    """

    required_obs = ("state",)

    def __init__(self, checkpoint=None, log: str = "", size: float = 1.0, repeat: int = 1):
        self.log, self.size, self.repeat = log, size, repeat

    def _write(self, event: dict) -> None:
        import json

        self.events.append(event)
        if self.log:
            with open(self.log, "a") as handle:
                handle.write(json.dumps(event) + "\n")

    def reset(self, task):
        self.space, self.calls, self.state, self.events = task.action_space, 0, None, []

    def observe(self, obs):
        self.state = np.asarray(obs["state"], dtype=np.float32)
        self._write({"kind": "obs", "state": self.state.tolist()})

    def infer(self, obs):
        self.calls += 1
        self._write({"kind": "infer", "call": self.calls})
        shape = self.space.shape
        joint_targets = self.state.shape == shape
        if joint_targets:
            stay = self.state.copy()
        else:
            stay = np.zeros(shape, dtype=np.float32)
            stay[-1] = -1.0  # the gripper open, as before the first command
        if self.calls > 1:
            return stay[None]
        move = stay.copy()
        if joint_targets:
            move[:7] += self.size
            move[8:15] += self.size
        else:
            move[0] = self.size
        move = np.clip(move, self.space.low, self.space.high)
        return np.repeat(move[None], self.repeat, axis=0)


class _FaultOnSeed(HoldPolicy):
    """Holds, and on the ``at``-th call of the episode of seed ``seed`` calls ``fault``."""

    def __init__(self, checkpoint=None, seed: int = 1, at: int = 5):
        super().__init__(checkpoint)
        self.fault_seed, self.at = seed, at

    def reset(self, task):
        super().reset(task)
        self.calls, self.armed = 0, task.seed == self.fault_seed

    def infer(self, obs):
        self.calls += 1
        if self.armed and self.calls == self.at:
            self.fault()
        return super().infer(obs)

    def fault(self) -> None:
        raise NotImplementedError


class Unwound(BaseException):
    """A BaseException of a policy's own, neither an Exception nor an exit."""


class ExitingPolicy(_FaultOnSeed):
    """Raises what ``raise_what`` names in one episode: ``exit`` is ``sys.exit(0)``, as an
    argument parser or a config loader does; ``generator`` a GeneratorExit; ``custom`` a
    BaseException subclass of its own."""

    def __init__(self, checkpoint=None, seed: int = 1, at: int = 5, raise_what: str = "exit"):
        super().__init__(checkpoint, seed, at)
        self.raise_what = raise_what

    def fault(self) -> None:
        import sys

        if self.raise_what == "exit":
            sys.exit(0)
        raise GeneratorExit() if self.raise_what == "generator" else Unwound("unwound")


class BlockingPolicy(_FaultOnSeed):
    """Never returns from one call: waits for an event nobody sets."""

    def fault(self) -> None:
        import threading

        threading.Event().wait()


class SegfaultingPolicy(_FaultOnSeed):
    """Reads address 0 in one call: the process dies of SIGSEGV."""

    def fault(self) -> None:
        import ctypes

        ctypes.string_at(0)


class HelperSpawningPolicy(HoldPolicy):
    """Starts a helper process (``sleep 600``) at every reset, as a policy with a renderer or
    a server of its own does, and never stops it; each helper's pid is appended to
    ``pid_file``."""

    def __init__(self, checkpoint=None, pid_file: str = ""):
        super().__init__(checkpoint)
        self.pid_file = pid_file

    def reset(self, task):
        import subprocess

        super().reset(task)
        helper = subprocess.Popen(["sleep", "600"], stdin=subprocess.DEVNULL,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        with open(self.pid_file, "a") as handle:
            handle.write(f"{helper.pid}\n")


class ParsingPolicy(HoldPolicy):
    """Parses ``argv`` with argparse in its constructor, as a policy with options of its own
    does: ``--help`` prints the help and exits 0, an unknown option exits 2."""

    def __init__(self, checkpoint=None, argv: str = "--help"):
        import argparse

        super().__init__(checkpoint)
        parser = argparse.ArgumentParser(prog="parsing-policy")
        parser.add_argument("--temperature", type=float, default=1.0)
        self.options = parser.parse_args(argv.split())


def _learned_with_a_fault(fault_in: str):
    """A tiny ReactVLA (a checkpoint folder) that, in the episode of seed ``seed``, raises
    (``raise``: its observation is malformed, in the batched pass; ``exit``: a stray
    ``sys.exit`` there), blocks for ever (``block``: in its reset, on the slot's own
    thread), raises KeyboardInterrupt itself (``interrupt``, in its reset) or ends its
    process (``die``, in its reset): what ``--batch-episodes`` must keep to that one
    episode."""
    from reactvla_bench.policies.reactvla.policy import ReactVLAPolicy

    class Learned(ReactVLAPolicy):
        def __init__(self, checkpoint=None, seed: int = 1, **kwargs):
            super().__init__(checkpoint, **kwargs)
            self.fault_seed, self.armed = seed, False

        def fork_state(self):
            self.armed = False

        def reset(self, task):
            super().reset(task)
            self.armed = task.seed == self.fault_seed
            if self.armed and fault_in == "block":
                import threading

                threading.Event().wait()
            if self.armed and fault_in == "interrupt":
                raise KeyboardInterrupt
            if self.armed and fault_in == "die":
                import os

                os._exit(3)

        def batch(self, obs):
            if self.armed and fault_in == "raise":
                raise ValueError("a malformed observation")
            if self.armed and fault_in == "exit":
                raise SystemExit(1)
            return super().batch(obs)

    return Learned


def RaisingLearned(checkpoint=None, **kwargs):
    return _learned_with_a_fault("raise")(checkpoint, **kwargs)


def BlockingLearned(checkpoint=None, **kwargs):
    return _learned_with_a_fault("block")(checkpoint, **kwargs)


def ExitingLearned(checkpoint=None, **kwargs):
    return _learned_with_a_fault("exit")(checkpoint, **kwargs)


def InterruptingLearned(checkpoint=None, **kwargs):
    return _learned_with_a_fault("interrupt")(checkpoint, **kwargs)


def DyingLearned(checkpoint=None, **kwargs):
    return _learned_with_a_fault("die")(checkpoint, **kwargs)
