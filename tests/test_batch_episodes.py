"""``--batch-episodes N`` (lockstep.py): N episodes at once per worker, their policy calls
answered together, each row the one the policy gives in-process with ``batch_rows`` N."""

from __future__ import annotations

import numpy as np
import pytest
from test_run_cli import cli

from reactvla_bench.config import RunConfig
from reactvla_bench.errors import SetupError
from reactvla_bench.evaluate import evaluate
from reactvla_bench.harness import Timing
from reactvla_bench.policies.base import Guide
from reactvla_bench.results import read_rows

pytest.importorskip("torch")

ENV = "RoboIMI-Transfer-v0"
# what an episode did; its timing columns (latency, wall time, the serving columns) differ
OUTCOME = ("seed", "success", "steps", "cumulative_reward", "max_reward", "error",
           "inference_calls", "boundary_jump_mean", "prefix_error_mean")


def run(tmp_path, name, checkpoint, policy, timing, **config):
    out = tmp_path / f"{name}.csv"
    report = evaluate(RunConfig(policy=policy, env_id=ENV, out=str(out), checkpoint=checkpoint,
                                episodes=3, seed=40, max_steps=16, timing=timing, **config))
    return {int(row["seed"]): {key: row[key] for key in OUTCOME} for row in report.rows}, \
        report.rows


@pytest.mark.parametrize("policy, executor, workers", [
    ("reactvla", "rtc:s=d", 1), ("reactvla", "sync", 1), ("diffusion", "rtc:s=d", 1),
    ("reactvla", "bid", 1),  # infer_samples: each session's own pass
    ("reactvla", "rtc:s=d", 2),  # two workers of two slots each
])
def test_batched_episodes_give_the_rows_of_the_policy_with_batch_rows(
        tmp_path, learned_checkpoints, policy, executor, workers):
    """Three episodes on two slots (passes of two, of one at the end) against the same
    episodes one at a time with batch_rows 2: the same rows, number for number. Fails if a
    row drew another session's noise, or was guided towards another row's prefix."""
    kwargs = {"n_action_steps": 4} if policy == "reactvla" else {}
    timing = Timing(executor=executor, latency="" if executor == "sync" else "steps:2")
    alone, _ = run(tmp_path, "alone", learned_checkpoints[policy], policy, timing,
                   policy_kwargs={**kwargs, "batch_rows": 2})
    together, rows = run(tmp_path, "together", learned_checkpoints[policy], policy, timing,
                         policy_kwargs=kwargs, batch_episodes=2, workers=workers)
    assert together == alone
    assert not any(row["error"] for row in rows)
    # rows keyed as the policy's own; each says how many requests shared its passes
    assert all(row["policy_kwargs"] == rows[0]["policy_kwargs"] for row in rows)
    assert "batch_rows" not in rows[0]["policy_kwargs"]
    sizes = [float(row["server_batch_mean"]) for row in rows]
    assert max(sizes) > 1.0 and all(1.0 <= size <= 2.0 for size in sizes), sizes


@pytest.mark.parametrize("policy", ["reactvla", "diffusion"])
def test_a_guided_batch_answers_each_session_as_alone(learned_checkpoints, policy):
    """Three sessions' guided requests in one pass, each towards its own prefix: each row
    is what that session's own infer_guided gives (with the same batch_rows); a request
    with a malformed prefix fails alone."""
    import gymnasium as gym

    from reactvla_bench.build import policy_from

    shared = policy_from(policy, learned_checkpoints[policy], {"batch_rows": 3}, "cpu")
    own = policy_from(policy, learned_checkpoints[policy], {"batch_rows": 3}, "cpu")
    env = gym.make(ENV, **shared.env_kwargs)
    obs, _ = env.reset(seed=3)
    env.close()
    rng = np.random.default_rng(0)
    prefixes = [rng.normal(size=(3, 16)).astype(np.float32) for _ in range(3)]
    weights = np.array([1.0, 0.5, 0.25])
    sessions = [shared.fork() for _ in range(3)]
    for i, session in enumerate(sessions):
        session.generator.manual_seed(100 + i)
    guides = [Guide(prefix, weights, 5.0, "capped") for prefix in prefixes]
    bad = Guide(np.zeros((3, 5), np.float32), weights, 5.0, "capped")  # 5 action values
    rows = shared.infer_guided_batch([(sessions[0], obs, guides[0]), (sessions[1], obs, bad),
                                      (sessions[1], obs, guides[1]),
                                      (sessions[2], obs, guides[2])])
    assert isinstance(rows[1], Exception)
    for i, row in zip((0, 1, 2), (rows[0], rows[2], rows[3]), strict=True):
        alone = own.fork()
        alone.generator.manual_seed(100 + i)
        expected = alone.infer_guided(obs, prefixes[i], weights, 5.0, "capped")
        np.testing.assert_array_equal(row, expected)
    assert not np.array_equal(rows[0], rows[2])  # the prefixes differ, so do the chunks


def test_infer_guided_alone_is_the_guided_sampler_itself(learned_checkpoints):
    """A pass of one, as the rtc rows committed before the batched path were made: the
    observation encoded, the noise drawn from the session's generator, the guided sampler
    run, bit for bit."""
    import gymnasium as gym
    import torch

    from reactvla_bench.build import policy_from
    from reactvla_bench.policies.common.guidance import guidance_target, sample_flow_guided

    policy = policy_from("reactvla", learned_checkpoints["reactvla"], {}, "cpu")
    env = gym.make(ENV, **policy.env_kwargs)
    obs, _ = env.reset(seed=5)
    env.close()
    prefix = np.full((4, 16), 0.1, np.float32)
    weights = np.array([1.0, 1.0, 0.5, 0.0])
    twin = policy.fork()
    chunk = policy.infer_guided(obs, prefix, weights, 5.0)
    model, config = twin.model, twin.config
    with torch.no_grad():
        target, mask = guidance_target(model.normalizer.normalize, prefix, weights,
                                       config.horizon, 0, twin.device)
        condition = model.encode(twin.batch(obs))
        noise = torch.randn((1, config.horizon, config.action_dim), generator=twin.generator)
        expected = model.normalizer.unnormalize("action", sample_flow_guided(
            model.velocity(condition), noise, twin.inference_steps, target, mask, 5.0))
    np.testing.assert_array_equal(chunk, expected[0, :twin.n_action_steps].numpy())


def test_batched_episodes_refuse_what_they_cannot_keep(tmp_path, learned_checkpoints):
    """A latency read from each call's wall time, and a policy with no fork: one line
    each, before any episode."""
    common = dict(env_id=ENV, out=str(tmp_path / "r.csv"), episodes=2, max_steps=10,
                  batch_episodes=2)
    with pytest.raises(SetupError, match="measured latency model"):
        evaluate(RunConfig(policy="reactvla", checkpoint=learned_checkpoints["reactvla"],
                           timing=Timing(executor="async", latency="measured"), **common))
    with pytest.raises(SetupError, match="fork"):
        evaluate(RunConfig(policy="hold", **common))
    result = cli("run", "--policy", "reactvla", "--checkpoint", learned_checkpoints["reactvla"],
                 "--env", ENV, "--episodes", "2", "--max-steps", "10", "--executor", "async",
                 "--latency", "scale:2", "--batch-episodes", "2",
                 "--out", str(tmp_path / "cli.csv"))
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert "--batch-episodes 2" in result.stderr.strip().splitlines()[-1]


@pytest.mark.parametrize("policy, error, workers", [
    ("RaisingLearned", "a malformed observation", 1),  # raised in the shared pass
    ("ExitingLearned", "SystemExit", 1),  # a stray sys.exit there
    ("InterruptingLearned", "KeyboardInterrupt", 1),  # raised by the policy, on its slot
    ("DyingLearned", "worker process died", 1),  # its process ended beside the others
    ("DyingLearned", "worker process died", 2),  # ... with another worker beside it
])
def test_a_fault_in_one_batched_episode_is_its_own_row(tmp_path, learned_checkpoints,
                                                      policy, error, workers):
    """Seed 1's episode fails (in the shared pass, on its slot's thread, or with its
    process): its row holds the error, the other episodes, played beside it, are whole
    (where the process died, each is played again alone: the one that fails alone gets the
    row); the run's exit status says one failed."""
    out = tmp_path / "r.csv"
    result = cli("run", "--policy", f"harness_policies:{policy}",
                 "--checkpoint", learned_checkpoints["reactvla"], "--env", ENV,
                 "--episodes", "4", "--max-steps", "20", "--batch-episodes", "3",
                 "--workers", str(workers), "--episode-timeout", "60", "--out", str(out))
    assert result.returncode == 3, result.stderr
    rows = {int(row["seed"]): row for row in read_rows(out)}
    assert sorted(rows) == [0, 1, 2, 3]
    assert error in rows[1]["error"], rows[1]["error"]
    assert all(rows[seed]["error"] == "" and rows[seed]["steps"] == "20" for seed in (0, 2, 3))


def test_a_batched_episode_that_hangs_is_stopped_and_its_neighbours_replayed(
        tmp_path, learned_checkpoints):
    """Seed 1 blocks for ever in its reset: at its time limit the worker is stopped, its
    row says so, and the episodes it was playing beside it are played again, whole."""
    out = tmp_path / "r.csv"
    # 20 s: a failure guard only; an honest episode here takes well under a second
    result = cli("run", "--policy", "harness_policies:BlockingLearned",
                 "--checkpoint", learned_checkpoints["reactvla"], "--env", ENV,
                 "--episodes", "4", "--max-steps", "20", "--batch-episodes", "2",
                 "--episode-timeout", "20", "--out", str(out))
    assert result.returncode == 3, result.stderr
    rows = {int(row["seed"]): row for row in read_rows(out)}
    assert sorted(rows) == [0, 1, 2, 3]
    assert "timed out" in rows[1]["error"], rows[1]["error"]
    assert all(rows[seed]["error"] == "" and rows[seed]["steps"] == "20" for seed in (0, 2, 3))


def test_the_shared_policy_pads_every_pass_to_the_slots(learned_checkpoints):
    """The worker's policy pads its passes to N rows (so rows do not depend on who met in
    a pass), unless the user gave batch_rows; a policy without fork is refused."""
    from reactvla_bench.build import policy_from
    from reactvla_bench.lockstep import Lockstep
    from reactvla_bench.policies.base import traits_of
    from reactvla_bench.registry import make_policy

    policy = policy_from("reactvla", learned_checkpoints["reactvla"], {}, "cpu")
    Lockstep(policy, traits_of(policy), 3, {}).close()
    assert policy.batch_rows == 3
    given = policy_from("reactvla", learned_checkpoints["reactvla"], {"batch_rows": 5}, "cpu")
    Lockstep(given, traits_of(given), 3, {"batch_rows": 5}).close()
    assert given.batch_rows == 5
    # fewer rows than can meet in a pass: its shape would depend on who met in it
    for rows in (2, 0):
        few = policy_from("reactvla", learned_checkpoints["reactvla"], {"batch_rows": rows},
                          "cpu")
        with pytest.raises(SetupError, match="batch_rows must be at least 3"):
            Lockstep(few, traits_of(few), 3, {"batch_rows": rows})
    hold = make_policy("hold")
    with pytest.raises(SetupError, match="fork"):
        Lockstep(hold, traits_of(hold), 3, {})
