"""Batched inference: the ``Batcher`` that gathers requests, ``infer_batch`` and ``fork`` of the
learned policies, and ``serve --max-batch`` end to end. The oracle throughout is the same
request answered alone."""

from __future__ import annotations

import copy
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from reactvla_bench.evaluate import RunConfig, evaluate
from reactvla_bench.policies.base import TaskSpec, traits_of
from reactvla_bench.registry import make_policy, register_policy
from reactvla_bench.serving.batching import Batcher

sys.path.insert(0, str(Path(__file__).parent))
from harness_policies import LookingPolicy  # noqa: E402
from test_serving import served  # noqa: E402

ENV = "RoboIMI-Transfer-v0"
# a batched forward pass may round differently from a batch of one (BLAS blocking), so
# chunks agree to float32 rounding, not bit for bit
ATOL = 1e-5


# ------------------------------------------------------------------------------ the Batcher

class Recorder:
    """An infer_batch that answers obs * 10 and records each batch's observations; an
    observation "bad" makes the whole batch raise."""

    def __init__(self):
        self.batches: list[list] = []
        self.lock = threading.Lock()

    def __call__(self, requests):
        with self.lock:
            self.batches.append([obs for _, obs in requests])
        if any(obs == "bad" for _, obs in requests):
            raise ValueError("a bad observation")
        return [obs * 10 for _, obs in requests]


def submit_together(batcher, observations):
    """Each observation from its own thread at once; the answers (or errors) in order."""
    results: list = [None] * len(observations)
    barrier = threading.Barrier(len(observations))

    def ask(i):
        barrier.wait()
        try:
            results[i] = batcher.infer(f"session {i}", observations[i])
        except Exception as error:  # noqa: BLE001
            results[i] = error

    threads = [threading.Thread(target=ask, args=(i,)) for i in range(len(observations))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30)
    return results


def test_requests_of_every_connected_client_go_in_one_batch():
    """Four clients, all asking: one pass of four, without waiting out the (long) max wait;
    each answer is its own request's, with the batch's size."""
    record = Recorder()
    batcher = Batcher(record, max_batch=8, max_wait_s=30.0, clients=lambda: 4)
    answers = submit_together(batcher, [1, 2, 3, 4])
    batcher.close()
    assert [a.action for a in answers] == [10, 20, 30, 40]
    assert [sorted(b) for b in record.batches] == [[1, 2, 3, 4]]
    assert {a.batch_size for a in answers} == {4}
    assert all(a.queue_s >= 0 and a.compute_s >= 0 for a in answers)


def test_max_batch_caps_a_pass_and_no_wait_means_no_batching():
    record = Recorder()
    batcher = Batcher(record, max_batch=2, max_wait_s=30.0, clients=lambda: 4)
    answers = submit_together(batcher, [1, 2, 3, 4])
    batcher.close()
    assert sorted(len(b) for b in record.batches) == [2, 2]
    assert [a.action for a in answers] == [10, 20, 30, 40]
    record = Recorder()
    batcher = Batcher(record, max_batch=8, max_wait_s=0.0, clients=lambda: 4)
    for obs in (1, 2, 3):  # one after the other: each alone
        assert batcher.infer("s", obs).batch_size == 1
    batcher.close()
    assert record.batches == [[1], [2], [3]]


def test_a_failing_batch_fails_each_request_once_and_is_not_retried():
    """A pass that raises fails every request of it, each told the error once: a retry
    would run again the requests that had succeeded (a stateful policy would drift). A
    request that fails alone is infer_batch's to say, by its row (tests/
    test_hardening2_batching.py)."""
    record = Recorder()
    batcher = Batcher(record, max_batch=3, max_wait_s=30.0, clients=lambda: 3)
    answers = submit_together(batcher, [1, "bad", 3])
    batcher.close()
    assert all(isinstance(answer, ValueError) for answer in answers)
    assert len(record.batches) == 1  # the batch, nothing run again


def test_without_a_deadline_a_pass_waits_for_every_client():
    """max_wait_s=None: the pass waits for the slow client however long it takes (here
    longer than any deadline a test could afford to wait), and goes once a client leaves."""
    record = Recorder()
    clients = [2]
    batcher = Batcher(record, max_batch=4, max_wait_s=None, clients=lambda: clients[0])
    answers: dict = {}
    first = threading.Thread(target=lambda: answers.update(a=batcher.infer("a", 1).action))
    first.start()
    time.sleep(0.3)
    assert record.batches == []  # still waiting for the second client
    batcher.infer("b", 2)
    first.join(timeout=10)
    assert [sorted(batch) for batch in record.batches] == [[1, 2]]
    # a client that leaves: the pass waiting for it goes with the requests it has
    alone = threading.Thread(target=lambda: batcher.infer("c", 3))
    alone.start()
    time.sleep(0.3)
    assert len(record.batches) == 1
    clients[0] = 1
    batcher.poke()
    alone.join(timeout=10)
    batcher.close()
    assert [sorted(batch) for batch in record.batches] == [[1, 2], [3]]


def test_batcher_settings_are_checked():
    with pytest.raises(ValueError, match="max_batch"):
        Batcher(Recorder(), max_batch=0, max_wait_s=0.0)
    with pytest.raises(ValueError, match="max_wait"):
        Batcher(Recorder(), max_batch=2, max_wait_s=-1.0)


# ------------------------------------------------------------ the learned policies' batches



def episodes(count, env):
    """(task, first observation) of ``count`` episodes of seeds 0, 1, ..."""
    out = []
    for seed in range(count):
        obs, _ = env.reset(seed=seed)
        obs = copy.deepcopy(obs)  # the env may reuse its frame buffers
        out.append((TaskSpec(env_id=ENV, instruction="move the cube", control_hz=50.0,
                             observation_space=env.observation_space,
                             action_space=env.action_space, seed=seed), obs))
    return out


def solo_chunks(base, starts, calls=2):
    """Each episode alone on a fresh fork: its chunks of ``calls`` calls (observation
    history included: the same observation observed, then inferred, each call)."""
    chunks = []
    for task, obs in starts:
        session = base.fork()
        session.reset(task)
        mine = []
        for _ in range(calls):
            if traits_of(session).observe is not None:
                session.observe(obs)
            mine.append(session.infer(obs))
        chunks.append(mine)
    return chunks


CASES = [("reactvla", {}), ("act", {}), ("act", {"temporal_ensemble_coeff": 0.01}),
         ("diffusion", {}), ("diffusion", {"sampler": "ddim", "inference_steps": 5})]


@pytest.mark.parametrize(("policy", "kwargs"), CASES)
def test_a_batch_gives_each_session_its_own_chunks(policy, kwargs, learned_checkpoints, make_env):
    """Three episodes batched together, two calls each, equal each episode alone on a fresh
    fork (its own noise generator, history and, for ACT, temporal ensemble); and the
    episodes differ from each other, so a batch that mixed them up would show."""
    base = make_policy(policy, checkpoint=str(learned_checkpoints[policy]), **kwargs)
    env = make_env(ENV, image_size=32)
    starts = episodes(3, env)
    alone = solo_chunks(base, starts)
    sessions = [base.fork() for _ in starts]
    for session, (task, _) in zip(sessions, starts, strict=True):
        session.reset(task)
    together = [[], [], []]
    for _ in range(2):
        for session, (_, obs) in zip(sessions, starts, strict=True):
            if traits_of(session).observe is not None:
                session.observe(obs)
        for i, chunk in enumerate(base.infer_batch(
                [(session, obs) for session, (_, obs) in zip(sessions, starts, strict=True)])):
            together[i].append(chunk)
    for mine, theirs in zip(together, alone, strict=True):
        for a, b in zip(mine, theirs, strict=True):
            assert a.shape == b.shape
            np.testing.assert_allclose(a, b, atol=ATOL)
    assert np.abs(alone[0][0] - alone[1][0]).max() > 1e-4  # the episodes differ


@pytest.fixture(params=[1, 2, 4])
def torch_threads(request):
    """Torch's intra-op threads for the test (restored after): a GEMM splits a pass's rows
    between threads, so invariance must hold at each count a machine may use."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(request.param)
    yield request.param
    torch.set_num_threads(before)


@pytest.mark.parametrize(("policy", "kwargs"), CASES)
def test_with_fixed_batch_rows_a_batch_equals_each_session_alone_bit_for_bit(
        policy, kwargs, learned_checkpoints, make_env, torch_threads):
    """With ``batch_rows`` every pass has the same shape, so the rounding of a row cannot
    depend on its neighbours: three episodes batched (in two orders) give exactly the chunks
    each gives alone, padded; and padding itself changes a lone chunk by rounding only. At
    1, 2 and 4 threads (an odd row count, split unevenly between two threads, broke it)."""
    base = make_policy(policy, checkpoint=str(learned_checkpoints[policy]), batch_rows=4, **kwargs)
    env = make_env(ENV, image_size=32)
    starts = episodes(3, env)
    alone = solo_chunks(base, starts)
    for order in ([0, 1, 2], [2, 0, 1]):
        sessions = {i: base.fork() for i in order}
        for i in order:
            sessions[i].reset(starts[i][0])
        together: dict[int, list] = {i: [] for i in order}
        for _ in range(2):
            for i in order:
                if traits_of(sessions[i]).observe is not None:
                    sessions[i].observe(starts[i][1])
            chunks = base.infer_batch([(sessions[i], starts[i][1]) for i in order])
            for i, chunk in zip(order, chunks, strict=True):
                together[i].append(chunk)
        for i in order:
            for a, b in zip(together[i], alone[i], strict=True):
                np.testing.assert_array_equal(a, b)
    unpadded = solo_chunks(make_policy(policy, checkpoint=str(learned_checkpoints[policy]),
                                       **kwargs), starts)
    for a, b in zip(unpadded, alone, strict=True):
        np.testing.assert_allclose(a[0], b[0], atol=ATOL)


def test_batch_rows_must_not_be_negative(learned_checkpoints):
    with pytest.raises(ValueError, match="batch_rows"):
        make_policy("reactvla", checkpoint=str(learned_checkpoints["reactvla"]), batch_rows=-1)


@pytest.mark.parametrize("policy", ["reactvla", "diffusion"])
def test_a_failed_batch_leaves_every_session_as_it_was(policy, learned_checkpoints, make_env):
    """A pass fails in the model (after the noise is drawn): every session is left as it
    was (observation history, noise generator), so that asked again, alone, each answers as
    if the pass had never been tried. A malformed observation fails its own row alone,
    before the pass: its neighbours are answered by that pass as alone, and its session is
    left as it was."""
    from reactvla_bench.policies.common.noise import normal

    base = make_policy(policy, checkpoint=str(learned_checkpoints[policy]))
    env = make_env(ENV, image_size=32)
    starts = episodes(3, env)
    # each call and session a different state, so a history pushed twice would show
    calls = [[{**obs, "state": obs["state"] + 0.05 * (call + 1) * (i + 1)}
              for i, (_, obs) in enumerate(starts)] for call in range(3)]
    alone = []
    for i, (task, _) in enumerate(starts):
        session = base.fork()
        session.reset(task)
        mine = []
        for observations in calls:
            if traits_of(session).observe is not None:
                session.observe(observations[i])
            mine.append(session.infer(observations[i]))
        alone.append(mine)
    sessions = [base.fork() for _ in starts]
    for session, (task, _) in zip(sessions, starts, strict=True):
        session.reset(task)

    def observe(session, obs):
        if traits_of(session).observe is not None:
            session.observe(obs)

    def failing_model(batch, generators):
        normal((len(generators), 4), generators, "cpu")  # draws every row's noise, then
        raise RuntimeError("the model failed")

    for session, obs in zip(sessions, calls[0], strict=True):
        observe(session, obs)
    base.infer_batch(list(zip(sessions, calls[0], strict=True)))
    for session, obs in zip(sessions, calls[1], strict=True):
        observe(session, obs)
    base.generate = failing_model
    with pytest.raises(RuntimeError, match="the model failed"):
        base.infer_batch(list(zip(sessions, calls[1], strict=True)))
    base.__dict__.pop("generate")  # the model's own again
    for i, session in enumerate(sessions):
        (chunk,) = base.infer_batch([(session, calls[1][i])])
        np.testing.assert_allclose(chunk, alone[i][1], atol=ATOL)
    # call 2, session 2's observation malformed: refused by observe too, and its row alone
    malformed = {**calls[2][2], "state": calls[2][2]["state"][:3]}
    for session, obs in zip(sessions[:2], calls[2], strict=False):
        observe(session, obs)
    if traits_of(sessions[2]).observe is not None:
        with pytest.raises(ValueError, match="'state'"):
            sessions[2].observe(malformed)
    rows = base.infer_batch(list(zip(sessions, [*calls[2][:2], malformed], strict=True)))
    assert isinstance(rows[2], ValueError) and "'state'" in str(rows[2])
    for i in range(2):  # answered by the pass
        np.testing.assert_allclose(rows[i], alone[i][2], atol=ATOL)
    observe(sessions[2], calls[2][2])  # left as it was: the good observation as alone
    (chunk,) = base.infer_batch([(sessions[2], calls[2][2])])
    np.testing.assert_allclose(chunk, alone[2][2], atol=ATOL)


def test_infer_batch_refuses_sessions_of_another_model(learned_checkpoints):
    one = make_policy("reactvla", checkpoint=str(learned_checkpoints["reactvla"]))
    other = make_policy("reactvla", checkpoint=str(learned_checkpoints["reactvla"]))
    with pytest.raises(ValueError, match="forked from this policy"):
        one.infer_batch([(other, {})])


# ----------------------------------------------------------------- serve --max-batch, end to end

@pytest.mark.parametrize("ragged", [False, True])
def test_served_clients_are_batched_and_answered_as_alone(ragged, learned_checkpoints, make_env):
    """Three clients of a batching server (``--max-batch 4``), all asking at once: one
    forward pass of three, each reply its own episode's chunk as the policy alone in-process
    gives it: bit for bit with the server's padding to 4 rows (the policy alone with
    ``batch_rows=4``), to rounding when ragged (the policy alone as it is)."""
    from reactvla_bench.policies.remote.policy import RemotePolicy

    checkpoint = str(learned_checkpoints["reactvla"])
    env = make_env(ENV, image_size=32)
    starts = episodes(3, env)
    alone = solo_chunks(make_policy("reactvla", checkpoint=checkpoint,
                                    batch_rows=0 if ragged else 4), starts, calls=1)
    with served(lambda: make_policy("reactvla", checkpoint=checkpoint), "reactvla",
                max_clients=3, max_batch=4, max_wait_ms=30_000, ragged=ragged) as server:
        clients = [RemotePolicy(url=server.url) for _ in starts]
        for client, (task, _) in zip(clients, starts, strict=True):
            client.reset(task)
        replies: list = [None] * 3
        barrier = threading.Barrier(3)

        def ask(i):
            barrier.wait()
            replies[i] = clients[i].infer(starts[i][1])

        threads = [threading.Thread(target=ask, args=(i,)) for i in range(3)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=60)
        sizes = [client.last_batch_size for client in clients]
        for client in clients:
            client.close()
    assert sizes == [3, 3, 3]
    for reply, mine in zip(replies, alone, strict=True):
        if ragged:
            np.testing.assert_allclose(reply, mine[0], atol=ATOL)
        else:
            np.testing.assert_array_equal(reply, mine[0])


def test_a_run_against_a_batching_server_records_batches_and_equals_in_process(tmp_path):
    """Two workers against one batching server of a policy without fork (a copy per client,
    each answered by its own infer): the rewards of the in-process run, and the rows say
    how the calls were batched and how long they queued."""
    register_policy("looking", LookingPolicy)
    common = dict(env_id=ENV, episodes=4, seed=3, max_steps=40)
    local = evaluate(RunConfig(policy="looking", out=str(tmp_path / "local.csv"),
                               **common)).rows
    with served(lambda: make_policy("looking"), "looking", max_clients=2, max_batch=2,
                max_wait_ms=20) as server:
        remote = evaluate(RunConfig(policy="remote", out=str(tmp_path / "remote.csv"),
                                    policy_kwargs={"url": server.url}, workers=2,
                                    **common)).rows
    remote = sorted(remote, key=lambda row: int(row["seed"]))
    assert [row["seed"] for row in remote] == [row["seed"] for row in local]
    for mine, theirs in zip(remote, local, strict=True):
        assert mine["error"] == theirs["error"] == ""
        assert mine["cumulative_reward"] == theirs["cumulative_reward"]
        assert 1.0 <= float(mine["server_batch_mean"]) <= 2.0
        assert float(mine["queue_ms_mean"]) >= 0.0
        assert theirs["server_batch_mean"] == theirs["queue_ms_mean"] == ""


# ------------------------------------------------------------------- run --shared-policy

def test_shared_policy_workers_give_the_in_process_rows(tmp_path):
    """Two workers, one policy loaded once in the run's process: the rewards of the plain
    in-process run, rows under the policy's own name with the serving columns filled."""
    register_policy("looking", LookingPolicy)
    common = dict(policy="looking", env_id=ENV, episodes=4, seed=3, max_steps=40)
    local = evaluate(RunConfig(out=str(tmp_path / "local.csv"), **common)).rows
    shared = evaluate(RunConfig(out=str(tmp_path / "shared.csv"), workers=2,
                                shared_policy=True, **common)).rows
    assert [row["seed"] for row in shared] == [row["seed"] for row in local]
    for mine, theirs in zip(shared, local, strict=True):
        assert mine["policy"] == "looking" and mine["error"] == ""
        assert mine["cumulative_reward"] == theirs["cumulative_reward"]
        assert mine["steps"] == theirs["steps"] == "40"
        assert 1.0 <= float(mine["server_batch_mean"]) <= 2.0
        assert float(mine["server_ms_mean"]) > 0


def test_a_shared_policy_run_is_resumed_by_a_plain_one(tmp_path, learned_checkpoints):
    """A learned policy shared by two workers writes rows a plain run recognises as its
    own: run again without --shared-policy, it plays nothing."""
    out = str(tmp_path / "runs.csv")
    common = dict(policy="reactvla", checkpoint=str(learned_checkpoints["reactvla"]), env_id=ENV,
                  episodes=3, seed=0, max_steps=24, out=out)
    first = evaluate(RunConfig(workers=2, shared_policy=True, **common))
    assert first.played == 3 and all(row["error"] == "" for row in first.rows)
    assert all(float(row["server_batch_mean"]) >= 1.0 for row in first.rows)
    again = evaluate(RunConfig(**common))
    assert again.played == 0


def test_a_shared_policy_that_cannot_be_built_is_a_setup_error(tmp_path):
    from reactvla_bench.errors import SetupError

    with pytest.raises(SetupError, match="cannot build policy"):
        evaluate(RunConfig(policy="reactvla", checkpoint=str(tmp_path), env_id=ENV,
                           episodes=1, out=str(tmp_path / "x.csv"), workers=2,
                           shared_policy=True))
