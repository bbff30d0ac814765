"""The second attack on batched serving, item by item: a failed batch that made its good
requests run twice (6), and batched serving that was not batch-invariant under load (12).
Which requests share a pass is never left to timing here: the ``Batcher`` is driven with a
``clients()`` of the test's own and the second request sent only once the first is in hand,
and ``infer_batch`` is called with chosen groupings and orders of reset and observe (for
LeRobot, by tests/lerobot_interleave.py in LeRobot's environment)."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from reactvla_bench.policies.base import TaskSpec, traits_of
from reactvla_bench.registry import make_policy
from reactvla_bench.serving.batching import Batcher

sys.path.insert(0, str(Path(__file__).parent))
from test_lerobot_adapter import SERVER_ENV, checkpoints, python  # noqa: E402, F401 - fixtures

ENV = "RoboIMI-Transfer-v1"
GENEROUS = 120.0  # seconds: a deadline that only a hung batcher reaches


# ------------------------------------------------------- 6. a failed batch runs nothing twice

class Counted:
    """A session that counts its infer calls, around a policy of the default per-request
    path (no infer_batch of its own)."""

    def __init__(self, policy):
        self.policy, self.calls = policy, 0

    def reset(self, task):
        self.policy.reset(task)

    def infer(self, obs):
        self.calls += 1
        return self.policy.infer(obs)


class Pairing:
    """``clients()`` for a Batcher of two clients that tells the test when the batching thread
    holds a first request and waits for the second (it asks only then)."""

    def __init__(self):
        self.waiting = threading.Event()

    def __call__(self) -> int:
        self.waiting.set()
        return 2


def ask_in_order(batcher: Batcher, pairing: Pairing, first: tuple, second: tuple) -> list:
    """``first`` then ``second`` (session, obs), the second sent only once the batching thread
    holds the first, so both are certainly in one batch, in that order; their answers (or
    errors)."""
    results: list = [None, None]

    def ask(i, session, obs):
        try:
            results[i] = batcher.infer(session, obs)
        except Exception as error:  # noqa: BLE001
            results[i] = error

    pairing.waiting.clear()
    threads = [threading.Thread(target=ask, args=(0, *first), daemon=True)]
    threads[0].start()
    assert pairing.waiting.wait(GENEROUS), "the batcher never took the first request"
    threads.append(threading.Thread(target=ask, args=(1, *second), daemon=True))
    threads[1].start()
    for thread in threads:
        thread.join(GENEROUS)
    return results


def scripted_episode(steps: int) -> tuple[TaskSpec, list, list]:
    """The scripted expert alone on an episode: its task, observations and actions."""
    env = gym.make(ENV, obs_mode="state")
    obs, _ = env.reset(seed=4)
    task = TaskSpec(ENV, env.unwrapped.instruction, env.observation_space, env.action_space,
                    50.0, seed=4)
    policy = make_policy("scripted")
    policy.reset(task)
    observations, actions = [], []
    for _ in range(steps):
        observations.append(copy.deepcopy(obs))
        actions.append(policy.infer(obs))
        obs, *_ = env.step(actions[-1][0])
    env.close()
    return task, observations, actions


def test_6_a_neighbour_that_raises_leaves_a_stateful_policy_as_if_alone():
    """The attack: an honest client of the scripted expert (a stateful policy on the default
    per-request path: its expert advances a phase machine on each infer) shares every batch
    with a client whose observation makes the policy raise. The honest session's infer runs
    exactly once a request and its actions are those of the episode played alone (before:
    every batch that failed was retried request by request, so the honest request that had
    succeeded ran twice and its actions drifted, 144 of 150 calls in the attack)."""
    steps = 30
    task, observations, alone = scripted_episode(steps)
    honest, bad = Counted(make_policy("scripted")), Counted(make_policy("scripted"))
    honest.reset(task)
    bad.reset(task)
    broken = {"state": observations[0]["state"]}  # no env_state: the expert raises
    pairing = Pairing()
    batcher = Batcher(traits_of(honest.policy).infer_batch, max_batch=2, max_wait_s=GENEROUS,
                      clients=pairing)
    try:
        for step, obs in enumerate(observations):
            mine, theirs = (honest, obs), (bad, broken)
            pair = (mine, theirs) if step % 2 == 0 else (theirs, mine)  # either order
            answers = ask_in_order(batcher, pairing, *pair)
            ours, others = answers if step % 2 == 0 else answers[::-1]
            assert honest.calls == step + 1  # once a request, never retried
            assert isinstance(others, Exception)
            assert not isinstance(ours, Exception), ours
            np.testing.assert_array_equal(ours.action, alone[step])
            assert ours.batch_size == 2  # answered by the pass it shared
    finally:
        batcher.close()
    assert bad.calls == steps


class Rows:
    """An infer_batch that answers obs * 10, its row for a "bad" observation the exception
    that request raised (or, ``raising``, the whole batch raises); records each batch."""

    def __init__(self, raising: bool = False):
        self.raising, self.batches = raising, []

    def __call__(self, requests):
        self.batches.append([obs for _, obs in requests])
        if self.raising and any(obs == "bad" for _, obs in requests):
            raise ValueError("the whole pass failed")
        return [ValueError("a bad observation") if obs == "bad" else obs * 10
                for _, obs in requests]


def submit_three(batcher: Batcher, observations: list) -> list:
    """Three requests from three threads; the Batcher (clients() = 3, a long wait) runs them
    in one pass, since it starts a pass only once every client has one in."""
    results: list = [None] * 3

    def ask(i):
        try:
            results[i] = batcher.infer(f"session {i}", observations[i])
        except BaseException as error:  # noqa: BLE001
            results[i] = error

    join_all(batcher, [threading.Thread(target=ask, args=(i,), daemon=True)
                       for i in range(3)])
    return results


def join_all(batcher: Batcher, threads: list[threading.Thread]) -> None:
    """Start ``threads`` and wait for them all (up to GENEROUS seconds), or until the
    batching thread has died: then none of them will ever be answered."""
    for thread in threads:
        thread.start()
    deadline = time.monotonic() + GENEROUS
    while batcher._thread.is_alive() and time.monotonic() < deadline:
        alive = [thread for thread in threads if thread.is_alive()]
        if not alive:
            return
        alive[0].join(0.05)


def test_6_a_row_that_fails_fails_alone_in_the_same_pass():
    rows = Rows()
    batcher = Batcher(rows, max_batch=3, max_wait_s=GENEROUS, clients=lambda: 3)
    answers = submit_three(batcher, [1, "bad", 3])
    batcher.close()
    assert len(rows.batches) == 1  # one pass, nothing run again
    assert answers[0].action == 10 and answers[2].action == 30
    assert answers[0].batch_size == answers[2].batch_size == 3
    assert isinstance(answers[1], ValueError) and "bad observation" in str(answers[1])


def test_6_a_pass_that_raises_fails_each_request_once_and_is_not_retried():
    rows = Rows(raising=True)
    batcher = Batcher(rows, max_batch=3, max_wait_s=GENEROUS, clients=lambda: 3)
    answers = submit_three(batcher, [1, "bad", 3])
    batcher.close()
    assert len(rows.batches) == 1
    assert all(isinstance(a, ValueError) and "whole pass" in str(a) for a in answers)


def test_6_a_session_that_exits_fails_alone_and_the_batcher_lives_on():
    """SystemExit from one session's infer (the default per-request path) is that request's
    error, as a RuntimeError the server reports; its neighbours are answered and the
    batching thread serves the next batch (before: the thread died and every later request
    waited forever)."""

    class Exits:
        def infer(self, obs):
            raise SystemExit(0)

    class Echo:
        def infer(self, obs):
            return np.full((1, 2), obs, np.float32)

    sessions = [Echo(), Exits(), Echo()]
    batcher = Batcher(traits_of(Echo()).infer_batch, max_batch=3, max_wait_s=GENEROUS,
                      clients=lambda: 3)
    results: list = [None] * 3

    def ask(i):
        try:
            results[i] = batcher.infer(sessions[i], i)
        except BaseException as error:  # noqa: BLE001
            results[i] = error

    join_all(batcher, [threading.Thread(target=ask, args=(i,), daemon=True)
                       for i in range(3)])
    assert batcher._thread.is_alive(), "the batching thread died"
    assert isinstance(results[1], RuntimeError) and "SystemExit" in str(results[1])
    assert results[0].action[0, 0] == 0 and results[2].action[0, 0] == 2
    batcher.clients = lambda: 1
    assert batcher.infer(Echo(), 7).action[0, 0] == 7  # the thread still serves
    batcher.close()


# ----------------------------------- 12. batch-invariant under any composition and interleaving

# Schedules of operations on sessions forked from one loaded policy, each pass's rows chosen
# here: ("reset", s, e) session s starts episode e (forked at its first reset); ("observe", s)
# s observes its current observation (where the policy keeps a history); ("infer", [s, ...])
# one infer_batch of those sessions in that order, each on its current observation, which
# then moves on; ("bad", [s, ...], b) the same with b's state cut short, b fresh: a row that
# must fail alone, its neighbours answered by the pass and b left as it was.
CHECKPOINT_SCHEDULES = {
    # one pass of all each call, each session in each position of the pass in turn
    "together": [("reset", 0, 0), ("reset", 1, 1), ("reset", 2, 2),
                 *[step for order in ([2, 0, 1], [0, 1, 2], [1, 2, 0]) for step in (
                     ("observe", 0), ("observe", 1), ("observe", 2), ("infer", order))]],
    # regrouped each call, another session's reset between a session's observe and infer
    "regrouped": [("reset", 2, 2), ("reset", 0, 0), ("observe", 0), ("reset", 1, 1),
                  ("infer", [0]), ("observe", 2), ("observe", 1), ("infer", [2, 1]),
                  ("observe", 0), ("observe", 1), ("infer", [1, 0]), ("observe", 2),
                  ("infer", [2]), ("observe", 0), ("observe", 2), ("infer", [0, 2]),
                  ("observe", 1), ("infer", [1])],
    # a session that played part of one episode plays another
    "reused": [("reset", 0, 2), ("observe", 0), ("infer", [0]), ("reset", 1, 1),
               ("reset", 0, 0), *[step for _ in range(3) for step in (
                   ("observe", 1), ("observe", 0), ("infer", [1, 0]))],
               ("reset", 1, 2), *[step for _ in range(3) for step in (
                   ("observe", 1), ("infer", [1]))]],
    "bad-row": [("reset", 0, 0), ("reset", 1, 1), ("reset", 2, 2), ("observe", 0),
                ("observe", 2), ("bad", [0, 1, 2], 1),
                *[step for _ in range(2) for step in (
                    ("observe", 0), ("observe", 1), ("observe", 2), ("infer", [0, 1, 2]))],
                ("observe", 1), ("infer", [1])],
}


def play_schedule(base, tasks: list, observations: list, schedule: list) -> tuple[dict, list]:
    """``schedule`` on forks of ``base``: each (episode, call)'s chunks, and the errors its
    bad rows got."""
    sessions: dict[int, list] = {}  # session -> [policy, episode, call]
    chunks: dict[tuple[int, int], list] = {}
    errors: list = []
    for operation, *args in schedule:
        if operation == "reset":
            s, e = args
            sessions.setdefault(s, [base.fork(), e, 0])
            sessions[s][1:] = [e, 0]
            sessions[s][0].reset(tasks[e])
        elif operation == "observe":
            policy, e, c = sessions[args[0]]
            if traits_of(policy).observe is not None:
                policy.observe(observations[e][c])
        else:
            group, bad = args[0], args[1] if operation == "bad" else None
            requests = []
            for s in group:
                policy, e, c = sessions[s]
                obs = observations[e][c]
                requests.append((policy, {**obs, "state": obs["state"][:3]} if s == bad
                                 else obs))
            for s, row in zip(group, base.infer_batch(requests), strict=True):
                if s == bad:
                    errors.append(row)
                    continue
                assert not isinstance(row, BaseException), row
                _, e, c = sessions[s]
                chunks.setdefault((e, c), []).append(row)
                sessions[s][2] += 1
    return chunks, errors


@pytest.mark.parametrize(("policy", "kwargs"), [
    ("reactvla", {}), ("act", {}), ("act", {"temporal_ensemble_coeff": 0.01}),
    # DDPM draws noise at every step (each session's own generator): 10 of its steps show
    # it as well as the default 100, at a tenth of the time
    ("diffusion", {"inference_steps": 10}),
    ("diffusion", {"sampler": "ddim", "inference_steps": 5})])
def test_12_checkpoint_sessions_answer_as_alone_in_any_composition(policy, kwargs,
                                                                    learned_checkpoints, make_env):
    """Our learned policies (ReactVLA, ACT, Diffusion), every pass padded to 3 rows as
    ``serve --max-batch 3`` pads it: three episodes, three calls each (each call its own
    observation, so a history shows), played in the schedules above (grouped, regrouped
    each call with resets in between, a session reused, a malformed row in a pass), give
    every chunk bit for bit as the episode alone. The malformed row fails alone: before, it
    failed the whole pass (the server then ran each request again, alone)."""
    base = make_policy(policy, checkpoint=str(learned_checkpoints[policy]), batch_rows=3, **kwargs)
    env = make_env(ENV, image_size=32)
    tasks, observations = [], []
    for e in range(3):
        obs, _ = env.reset(seed=e)
        obs = copy.deepcopy(obs)
        tasks.append(TaskSpec(ENV, "move the cube", env.observation_space, env.action_space,
                              50.0, seed=e))
        observations.append([{**obs, "state": obs["state"] + 0.05 * c,
                              **({"images": {cam: np.roll(frame, 2 * c, axis=1) for cam, frame
                                             in obs["images"].items()}}
                                 if "images" in obs else {})} for c in range(3)])
    alone = {}
    for e in range(3):
        played, _ = play_schedule(base, tasks, observations, [
            ("reset", 0, e), *[step for _ in range(3) for step in (("observe", 0),
                                                                   ("infer", [0]))]])
        alone.update({key: chunks[0] for key, chunks in played.items()})
    assert np.abs(alone[0, 0] - alone[1, 0]).max() > 1e-6  # the episodes differ
    for name, schedule in CHECKPOINT_SCHEDULES.items():
        played, errors = play_schedule(base, tasks, observations, schedule)
        assert set(played) == set(alone), f"{name} did not play every call"
        for key, chunks in played.items():
            for chunk in chunks:
                differ = int((chunk != alone[key]).sum())
                assert differ == 0, (f"{name}: episode {key[0]} call {key[1]} differs from "
                                     f"alone in {differ} of {chunk.size} elements")
        assert all(isinstance(error, ValueError) and "'state'" in str(error)
                   for error in errors) and len(errors) == (name == "bad-row")


LEROBOT_HELPER = str(Path(__file__).parent / "lerobot_interleave.py")
EPISODES, CALLS = 3, 2


@pytest.mark.parametrize("kind", ["act", "diffusion", "smolvla"])
def test_12_lerobot_sessions_answer_as_alone_under_any_interleaving(
        python, checkpoints, kind, tmp_path):  # noqa: F811 - the fixtures imported above
    """Three episodes (two calls each, each call its own observation, so Diffusion's history
    shows) played on forked sessions of one loaded LeRobot policy in the schedules of
    tests/lerobot_interleave.py: grouped in one pass, regrouped with resets between another
    session's observe and infer, a session reused for another episode, a client's reset in
    the middle of another's reset and of passes, resets and observes from threads at once,
    and a malformed request in a pass. Every chunk equals the same episode's alone, bit for
    bit (every pass padded to 3 rows, as serve --max-batch 3 pads it), and the malformed row
    fails alone. Before, a session's reset took the module's queues, which every fork
    shares, as its own: a client resetting in the middle of another's reset gave both one
    set of queues (the failure under load: 92 of 128 elements of a chunk differed), one
    resetting in a pass emptied the queues the pass read, observes from threads at once ran
    the processors, which keep the transition in hand on themselves, on each other's data,
    and a malformed request failed every request of its pass."""
    env = gym.make("RoboIMI-PegSocket-v1", obs_mode="pixels", image_size=64)
    arrays = {"episodes": EPISODES, "calls": CALLS, "task": env.unwrapped.instruction}
    for e in range(EPISODES):
        obs, _ = env.reset(seed=e)
        for c in range(CALLS):
            arrays[f"state_{e}_{c}"] = obs["state"] + 0.1 * c
            arrays[f"top_{e}_{c}"] = np.roll(obs["images"]["top"], 3 * c, axis=1)
    env.close()
    np.savez(tmp_path / "episodes.npz", **arrays)
    extra = ["--vlm-dir", str(checkpoints / "smolvla" / "tiny_vlm")] if kind == "smolvla" \
        else []
    run = subprocess.run([python, LEROBOT_HELPER, "--checkpoint", str(checkpoints / kind),
                          "--obs", str(tmp_path / "episodes.npz"), "--out",
                          str(tmp_path / "chunks.npz"), *extra],
                         capture_output=True, text=True, env={**os.environ, **SERVER_ENV})
    assert run.returncode == 0, run.stderr[-2000:]
    with np.load(tmp_path / "chunks.npz") as data:
        results = {key: data[key] for key in data.files}
    errors = {key: str(value) for key, value in results.items() if key.startswith("error ")}
    assert not errors
    assert "row-error bad-row" in results, "the malformed request was not refused"
    alone = {key.removeprefix("alone "): value for key, value in results.items()
             if key.startswith("alone ")}
    assert len(alone) == EPISODES * CALLS
    schedules = {key.split(" ")[0] for key in results} - {"alone", "error", "row-error"}
    assert schedules == {"together", "regrouped", "reused", "preempted", "bad-row", "threads"}
    for schedule in sorted(schedules):
        played = {key: value for key, value in results.items()
                  if key.startswith(f"{schedule} ")}
        episodes = {" ".join(key.split(" ")[1:3]) for key in played}
        assert episodes == set(alone), f"{schedule} did not play every call"
        for key, chunk in played.items():
            expected = alone[" ".join(key.split(" ")[1:3])]
            differ = int((chunk != expected).sum())
            assert differ == 0, (f"{schedule}: episode and call {key.split(' ')[1:3]} differ "
                                 f"from alone in {differ} of {chunk.size} elements (max "
                                 f"{np.abs(chunk - expected).max():.3g})")
    assert np.abs(alone["0 0"] - alone["1 0"]).max() > 1e-6  # the episodes differ
    if kind == "diffusion":
        assert np.abs(alone["0 1"] - alone["0 0"]).max() > 1e-6  # the history counts
