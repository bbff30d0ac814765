"""Executors and latency models against their reference formulas, on a clock env whose
actions say which call and which chunk index they came from; and the sweep's determinism."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from reactvla_bench.errors import SettingError
from reactvla_bench.executors import parse_executor
from reactvla_bench.executors.chunking import ensemble_weights
from reactvla_bench.executors.future import FutureExecutor
from reactvla_bench.executors.rtc import prefix_weights
from reactvla_bench.harness import Timing, run_episode
from reactvla_bench.latency import parse_latency, quantile
from reactvla_bench.results import TIMING_COLUMNS

HOLD = -1.0


class ClockEnv(gym.Env):
    """Observes its step; records every action it is sent; 50 Hz."""

    metadata = {"render_fps": 50}
    control_hz = 50.0

    def __init__(self, steps: int = 40):
        self.observation_space = gym.spaces.Dict({"state": gym.spaces.Box(-1e9, 1e9, (1,))})
        self.action_space = gym.spaces.Box(-1e9, 1e9, (1,), np.float32)
        self.limit, self.actions = steps, []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.actions = 0, []
        return {"state": np.array([0.0], np.float32)}, {}

    def step(self, action):
        self.actions.append(float(action[0]))
        self.t += 1
        return ({"state": np.array([self.t], np.float32)}, 0.0, False, self.t >= self.limit,
                {})


class ClockPolicy:
    """Chunks of K actions 1000 * (call's step) + j + 1: action j of the chunk computed at
    step t. ``infer_guided`` records what it was given."""

    def __init__(self, k: int):
        self.k, self.guided = k, []

    def reset(self, task):
        self.guided = []

    def infer(self, obs):
        t = int(obs["state"][0])
        return np.array([[1000.0 * t + j + 1] for j in range(self.k)], np.float32)

    def infer_guided(self, obs, prefix, weights, max_guidance, guidance="capped"):
        self.guided.append((int(obs["state"][0]), prefix.copy(), weights.copy(), max_guidance))
        return self.infer(obs)


def executed(executor: str, latency: str | None, k: int, steps: int = 40,
             policy: ClockPolicy | None = None) -> list[float]:
    env = ClockEnv(steps)
    policy = policy or ClockPolicy(k)
    timing = Timing(executor=executor, latency=latency or "")
    outcome = run_episode(env, policy, "Clock", 0, timing, hold=lambda env, last: np.array(
        [HOLD], np.float32))
    assert not outcome.error, outcome.error
    return env.actions


def code(t: int, j: int) -> float:
    return 1000.0 * t + j + 1


def test_hold_holds_for_the_delay_then_runs_the_chunk_from_the_action_meant_for_now():
    # ms:40 at 50 Hz: 2 steps; chunk 6 computed at step 0, ready at 2, runs its actions
    # 2..5 at steps 2..5 (the stale-action rule), then the next call at 6
    got = executed("hold", "ms:40", 6, steps=12)
    assert got == [HOLD] * 2 + [code(0, j) for j in range(2, 6)] + [HOLD] * 2 + \
        [code(6, j) for j in range(2, 6)]
    # with s = 3: hold d, execute new[d:d + s], call
    got = executed("hold:s=3", "steps:2", 6, steps=10)
    assert got == [HOLD] * 2 + [code(0, j) for j in range(2, 5)] + [HOLD] * 2 + \
        [code(5, j) for j in range(2, 5)]


def test_async_starts_the_new_chunk_at_the_action_meant_for_now():
    # 2 steps of delay, chunks of 5: the next call starts when 2 actions are left
    got = executed("async", "steps:2", 5, steps=12)
    first = [HOLD, HOLD] + [code(0, j) for j in range(2, 5)]  # steps 0..4
    # call at step 3 (2 actions left: j = 3, 4), ready at 5 with its action 2
    second = [code(3, j) for j in range(2, 5)]  # steps 5..7
    third = [code(6, j) for j in range(2, 5)]  # call at 6, ready at 8
    assert got[:11] == first + second + third


def test_ensemble_is_acts_temporal_ensembling():
    got = executed("ensemble", "ms:0", 3, steps=6)
    for t, action in enumerate(got):
        predictions = [code(s, t - s) for s in range(max(0, t - 2), t + 1)]  # oldest first
        weights = np.exp(-0.01 * np.arange(len(predictions)))
        assert action == pytest.approx(float(np.dot(weights / weights.sum(), predictions)),
                                       rel=1e-6)
    np.testing.assert_allclose(ensemble_weights(3), np.exp([0, -0.01, -0.02]) /
                               np.exp([0, -0.01, -0.02]).sum())
    # with a delay, a chunk counts from the step it is ready on
    got = executed("ensemble", "steps:1", 3, steps=5)
    assert got[0] == HOLD and got[1] == code(0, 1)
    assert got[2] == pytest.approx(float(np.dot(ensemble_weights(2), [code(0, 2),
                                                                      code(1, 1)])), rel=1e-6)


@pytest.mark.parametrize("aggregate, blend", [
    ("weighted_average", lambda old, new: 0.3 * old + 0.7 * new),
    ("average", lambda old, new: 0.5 * old + 0.5 * new),
    ("latest_only", lambda old, new: new),
    ("conservative", lambda old, new: 0.7 * old + 0.3 * new)])
def test_blend_merges_the_overlap_as_lerobot_does(aggregate, blend):
    # chunks of 4, threshold 0.5: a call once 2 actions are queued; 1 step of delay
    got = executed(f"blend:aggregate={aggregate}", "steps:1", 4, steps=6)
    assert got[0] == HOLD  # the first chunk is ready at step 1
    assert got[1:3] == [code(0, 1), code(0, 2)]
    # a call at step 2 (queue: steps 2, 3 -> 2 <= 0.5 * 4), ready at 3: its actions for
    # steps 3 merge with the queue, for 4 and 5 are new
    assert got[3] == pytest.approx(blend(code(0, 3), code(2, 1)), rel=1e-6)
    assert got[4] == code(2, 2)


def test_rtc_guides_towards_the_rest_of_the_chunk_with_the_papers_weights():
    policy = ClockPolicy(6)
    got = executed("rtc:horizon=3", "steps:2", 6, steps=12, policy=policy)
    # the first chunk unguided, ready at 2 with its action 2; the next call once its
    # action 3 is next (step 3): the prefix is the chunk's actions 3..5, for steps 3..5
    t, prefix, weights, beta = policy.guided[0]
    assert t == 3 and beta == 5.0
    np.testing.assert_array_equal(prefix[:, 0], [code(0, 3), code(0, 4), code(0, 5)])
    np.testing.assert_allclose(weights, prefix_weights(2, 3, 3, "exp"))
    # the robot executes the prefix's first d actions while the chunk computes, then the
    # new chunk from its action d
    assert got[3:5] == list(prefix[:2, 0])
    assert got[5] == code(3, 2)
    # the default s = max(1, d): a call every d steps, the prefix H - s long, soft-masked
    policy = ClockPolicy(6)
    executed("rtc", "steps:2", 6, steps=12, policy=policy)
    assert [t for t, _, _, _ in policy.guided][:3] == [2, 4, 6]
    assert [len(p) for _, p, _, _ in policy.guided][:2] == [4, 4]
    linear = np.array([1.0, 1.0, 2 / 3, 1 / 3])  # start 2, end 4: (d - 1 - j) / 3 + 1
    np.testing.assert_allclose(policy.guided[0][2], linear * np.expm1(linear) / (np.e - 1),
                               rtol=1e-6)
    # version 1's cadence (the call when d actions are left) is hard masking
    policy = ClockPolicy(6)
    executed("rtc:s=4", "steps:2", 6, steps=12, policy=policy)
    np.testing.assert_allclose(policy.guided[0][2], [1.0, 1.0])


@pytest.mark.parametrize("executor", ["hold", "async", "continue", "rtc:s={k}", "hard:s={k}",
                                      "blend:aggregate=latest_only,threshold=0",
                                      "async:horizon=100", "hold:s={k}", "async:s={k}"])
@pytest.mark.parametrize("k", [1, 5])
def test_at_zero_latency_the_executors_that_should_are_sync(executor, k):
    assert executed(executor.format(k=k), "ms:0", k) == executed("sync", None, k)


def test_ensemble_of_single_actions_at_zero_latency_is_sync():
    assert executed("ensemble", "steps:0", 1) == executed("sync", None, 1)
    assert executed("ensemble", "steps:0", 3) != executed("sync", None, 3)


def test_the_executors_equal_sync_at_zero_latency_on_roboimi():
    from reactvla_bench.registry import make_policy

    env = gym.make("RoboIMI-PegSocket-v1", obs_mode="state", max_episode_steps=120)
    reference = run_episode(env, make_policy("scripted", chunk=10), "RoboIMI-PegSocket-v1",
                            3, Timing())
    for executor in ("hold", "async", "blend:aggregate=latest_only,threshold=0"):
        outcome = run_episode(env, make_policy("scripted", chunk=10), "RoboIMI-PegSocket-v1",
                              3, Timing(executor=executor, latency="ms:0"))
        assert outcome.cumulative_reward == reference.cumulative_reward
        assert outcome.term_steps == reference.term_steps
    env.close()


def test_rtc_refuses_a_policy_without_guided_inference(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "reactvla_bench", "run", "--policy", "scripted", "--env",
         "RoboIMI-PegSocket-v1", "--episodes", "1", "--max-steps", "5", "--executor", "rtc",
         "--latency", "ms:40", "--out", str(tmp_path / "r.csv")],
        capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1
    assert "executor 'rtc' needs a policy with infer_guided()" in result.stderr
    assert "'scripted' has none" in result.stderr


# ------------------------------------------------------------------------ latency models

def test_fixed_latencies_round_up_to_control_steps():
    model = parse_latency("ms:50").episode(0, 0.02)
    assert [model.predict(), model.delay(1.0)] == [3, 3]
    assert parse_latency("ms:40").episode(0, 0.02).delay(0.0) == 2  # exactly two periods
    assert parse_latency("ms:0").episode(0, 0.02).delay(5.0) == 0
    assert parse_latency("steps:4").episode(9, 0.02).delay(0.0) == 4
    measured = parse_latency("measured").episode(0, 0.02)
    assert measured.predict() is None and measured.delay(0.021) == 2 and measured.expected() == 2
    assert parse_latency("scale:3").episode(0, 0.02).delay(0.015) == 3  # 45 ms


def test_a_profile_is_drawn_from_the_episode_seed():
    model = parse_latency("profile:p0=0,p50=30,p100=90")
    assert model.spec == "profile:p0=0,p50=30,p100=90"
    def draws(seed: int, measured: float = 0.0) -> list[int]:
        episode = model.episode(seed, 0.02)
        return [episode.delay(measured) for _ in range(200)]

    stream = draws(5, measured=123.0)  # the measured time plays no part
    assert stream == draws(5)
    assert stream != draws(6)  # another episode, another stream
    # the quantile function: piecewise linear through the points
    knots = model.profiles[0]
    assert quantile(knots, 0.25) == 15.0 and quantile(knots, 0.75) == 60.0
    steps = np.array(stream)
    # E[ceil(L / 20 ms)] under that quantile function: 1/3 + 2/6 + 2/12 + 3/6 + 4/6 + 5/12
    assert set(steps) <= {1, 2, 3, 4, 5} and abs(steps.mean() - 29 / 12) < 0.3


def test_a_profile_replays_a_results_files_latencies(tmp_path):
    path = tmp_path / "gpu.csv"
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["env_id", "policy", "seed", "cumulative_reward", "success", "steps",
                         "latency_ms_p50", "latency_ms_p95", "latency_ms_p99"])
        writer.writerow(["E", "fast", 0, 1, 1, 10, 10, 15, 19])
        writer.writerow(["E", "fast", 1, 1, 1, 10, 30, 35, 39])
        writer.writerow(["E", "slow", 0, 1, 1, 10, 300, 350, 390])
    with pytest.raises(SettingError, match="several policies"):
        parse_latency(f"profile:{path}")
    model = parse_latency(f"profile:{path}#policy=fast")
    assert model.spec.startswith("profile:gpu.csv#policy=fast@") and len(model.profiles) == 2
    # each episode follows one recorded episode's percentiles (1 or 2 steps at 50 Hz)
    for seed in range(10):
        episode = model.episode(seed, 0.02)
        delays = {episode.delay(0.0) for _ in range(50)}
        assert delays in ({1}, {2})
    with pytest.raises(SettingError, match="no rows"):
        parse_latency(f"profile:{path}#policy=nobody")


@pytest.mark.parametrize("spec, problem", [
    ("ms:-1", "must be a finite number >= 0"), ("steps:1.5", "whole number"),
    ("fast", "must be ms:N"), ("ms:", "needs a value"), ("profile:p50=3,p95=1", "decrease"),
    ("profile:q50=3", "p50=12"), ("profile:missing.csv", "does not exist"),
    ("measured:2", "takes no argument")])
def test_bad_latency_specs_are_one_line(spec, problem):
    with pytest.raises(SettingError, match=problem):
        parse_latency(spec)


def test_timing_settings_of_earlier_versions_still_mean_what_they_meant():
    assert Timing("simulated", latency_ms=100).executor == "hold"
    assert Timing("simulated", latency_ms=100).latency == "ms:100"
    assert Timing("simulated", continue_chunk=True).executor == "continue"
    assert Timing("simulated").latency == "measured"
    assert Timing().executor == "sync" and Timing().latency == ""
    assert Timing(executor="rtc:horizon=4").mode == "simulated"
    with pytest.raises(SettingError, match="does not apply to the sync executor"):
        Timing(latency="ms:5")
    with pytest.raises(SettingError, match="is the continue executor"):
        Timing(executor="hold", continue_chunk=True)
    with pytest.raises(SettingError, match="rtc:beta=-1"):
        Timing(executor="rtc:beta=-1")
    assert parse_executor("blend:threshold=0.25,aggregate=average").spec == \
        "blend:aggregate=average,threshold=0.25"


# ------------------------------------------------------------------------ the sweep

def sweep(tmp_path: Path, out: str, workers: int, *extra: str) -> list[dict[str, str]]:
    result = subprocess.run(
        [sys.executable, "-m", "reactvla_bench", "sweep", "--policy", "scripted",
         "--policy-kwargs", "chunk=5", "--env", "RoboIMI-Transfer-v1", "--episodes", "2",
         "--seed", "1000", "--max-steps", "120", "--workers", str(workers),
         "--out", str(tmp_path / out), *extra],
        capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    with open(tmp_path / out, newline="") as handle:
        return list(csv.DictReader(handle))


def measured_columns(rows):
    skip = TIMING_COLUMNS | {"git_commit", "host", "finished_at", "package_version"}
    return sorted(tuple((k, v) for k, v in row.items() if k not in skip) for row in rows)


def test_a_sweep_is_deterministic_across_repeats_and_workers(tmp_path):
    points = ["--latency-ms", "0,60", "--delay-steps", "2", "--latency",
              "profile:p0=0,p50=30,p100=90", "--executor", "async", "ensemble"]
    one = sweep(tmp_path, "one.csv", 1, *points)
    assert len(one) == 2 * 4 * 2  # executors x latency points x episodes
    assert {row["latency_model"] for row in one} == {"ms:0", "ms:60", "steps:2",
                                                     "profile:p0=0,p50=30,p100=90"}
    again = sweep(tmp_path, "again.csv", 1, *points)
    two = sweep(tmp_path, "two.csv", 2, *points)
    assert measured_columns(one) == measured_columns(again) == measured_columns(two)
    # the points differ from one another (the latency matters), and pair by seed
    rewards = {(row["executor"], row["latency_model"]): row["cumulative_reward"]
               for row in one if row["seed"] == "1000"}
    assert len(set(rewards.values())) > 1
    # resuming plays nothing
    result = subprocess.run(
        [sys.executable, "-m", "reactvla_bench", "sweep", "--policy", "scripted",
         "--policy-kwargs", "chunk=5", "--env", "RoboIMI-Transfer-v1", "--episodes", "2",
         "--seed", "1000", "--max-steps", "120", "--out", str(tmp_path / "one.csv"), *points],
        capture_output=True, text=True, timeout=600)
    assert "0 episodes played" in result.stdout and result.returncode == 0


def test_sweep_usage_errors_are_one_line(tmp_path):
    for extra, message in ((["--executor", "hold"], "needs latency points"),
                           (["--latency-ms", "0,x"], "comma-separated numbers"),
                           (["--delay-steps", "1.5"], "whole numbers"),
                           (["--latency-ms", "0,0"], "names a latency point twice"),
                           (["--latency-ms", "10", "--executor", "warp"], "--executor must")):
        result = subprocess.run(
            [sys.executable, "-m", "reactvla_bench", "sweep", "--policy", "scripted", "--env",
             "RoboIMI-Transfer-v1", "--out", str(tmp_path / "x.csv"), *extra],
            capture_output=True, text=True, timeout=120)
        assert result.returncode == 2, (extra, result.stderr)
        assert message in result.stderr and result.stderr.count("\n") == 1, result.stderr


def test_an_executor_from_another_distribution_plugs_in(tmp_path):
    from test_run_cli import cli

    dist = tmp_path / "site" / "toy_executor-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-executor\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[reactvla_bench.executors]\npause = toy_executor:PauseExecutor\n")
    site = str(tmp_path / "site")
    listed = cli("list", extra_path=site)
    assert "pause      each chunk whole, then a pause" in listed.stdout
    out = tmp_path / "r.csv"
    run = cli("run", "--policy", "scripted", "--policy-kwargs", "chunk=5", "--env",
              "RoboIMI-Transfer-v1", "--episodes", "2", "--max-steps", "20", "--workers", "2",
              "--executor", "pause:pause=2", "--latency", "ms:0", "--out", str(out),
              extra_path=site)
    assert run.returncode == 0, run.stderr
    with open(out, newline="") as handle:
        rows = list(csv.DictReader(handle))
    # 5 actions, then 2 held steps: calls at steps 0, 7, 14
    assert {(row["executor"], row["inference_calls"]) for row in rows} == {("pause:pause=2",
                                                                           "3")}


# ------------------------------------------------------- version 2: one stale-action rule

class StepPolicy:
    """Chunks whose action j is t + j: the step it is meant for."""

    def __init__(self, k: int):
        self.k = k

    def reset(self, task):
        pass

    def infer(self, obs):
        t = float(obs["state"][0])
        return np.array([[t + j] for j in range(self.k)], np.float32)

    def infer_guided(self, obs, prefix, weights, max_guidance, guidance="capped"):
        return self.infer(obs)

    def infer_samples(self, obs, n, weak=False):
        return np.stack([self.infer(obs)] * n)


def played(executor, latency: str, policy, steps: int = 40):
    """(what the env was sent, the outcome) of one ClockEnv episode."""
    env = ClockEnv(steps)
    timing = Timing(executor=executor, latency=latency)
    outcome = run_episode(env, policy, "Clock", 0, timing,
                          hold=lambda env, last: np.array([HOLD], np.float32),
                          executor=executor if not isinstance(executor, str) else None)
    assert not outcome.error, outcome.error
    return env.actions, outcome


class ClockFuture(FutureExecutor):
    """``future`` with ClockEnv's state model: its state is its step, so the state at
    t + d_hat is t + d_hat (the servo model would show the command for t + d_hat - 1)."""

    def predict_state(self, state, t, d_hat):
        return np.array([t + d_hat], np.float32)


def every_executor() -> list[str]:
    from reactvla_bench.executors import BUILTIN

    return sorted(set(BUILTIN) - {"sync"}) + ["pause", "async:s=d", "hold:s=2", "rtc:s=3"]


@pytest.mark.parametrize("name", every_executor())
@pytest.mark.parametrize("d", [0, 1, 3, 7])
@pytest.mark.parametrize("k", [1, 4, 8])
def test_no_executor_sends_an_action_whose_step_has_passed(name, d, k):
    if name == "pause":  # the entry point of tests/toy_executor.py, built here directly
        from toy_executor import PauseExecutor

        executor: object = PauseExecutor(pause=1)
        timing_name = "hold"
    elif name == "future":  # with the clock's own state model (ClockFuture)
        executor, timing_name = ClockFuture(), name
    else:
        executor, timing_name = None, name
    env = ClockEnv(40)
    outcome = run_episode(env, StepPolicy(k), "Clock", 0,
                          Timing(executor=timing_name, latency=f"steps:{d}"),
                          hold=lambda env, last: np.array([HOLD], np.float32),
                          executor=executor)
    assert not outcome.error, outcome.error
    sent = [(t, a) for t, a in enumerate(env.actions) if a != HOLD]
    # a chunk no longer than the delay has no action for any step after its arrival (but
    # future's, from its second call on: their origin is the step they arrive at)
    assert bool(sent) == (d < k or name in ("continue", "future")), sent[:5]
    stale = [(t, a) for t, a in sent if a != pytest.approx(t, abs=1e-4)]
    if name == "continue":  # the declared exception: stale as soon as there is a delay
        assert bool(stale) == (d > 0)
    else:
        assert not stale, stale[:5]


class RandomClockPolicy(ClockPolicy):
    """ClockPolicy's chunks (each action names its call and index) with extra samples
    for bid, some of them far off."""

    def infer_samples(self, obs, n, weak=False):
        chunk = self.infer(obs)
        return np.stack([chunk + 100.0 * i * (i % 2) for i in range(n)])


RUNS = ["sync", "hold", "hold:s=2", "async", "async:s=d", "async:s=3", "continue", "rtc:s=3",
        "hard:s=2", "bid", "future", "ensemble", "blend"]


def asked_or_run(name: str, d: int | str, k: int, asked: bool, executor=None):
    """(env's actions, outcome, wants calls) of one ClockEnv episode of ``name`` at ``d``
    steps of delay (or a latency spec), with the executor's runs (Executor.run) or,
    ``asked``, asked every step."""
    from reactvla_bench.executors import Executor

    latency = d if isinstance(d, str) else f"steps:{d}"
    timing = Timing(executor=name, latency="" if name == "sync" else latency)
    # future with the clock's own state model (the servo model would show it a command)
    if executor is None:
        executor = ClockFuture() if name == "future" else timing.executor_spec.build()
    base, calls = type(executor), [0]

    def wants(self, t, expected):
        calls[0] += 1
        return base.wants(self, t, expected)

    # a class that changes wants loses its inherited run (runs_of): declared again here
    attributes = {"wants": wants, "run": Executor.run if asked else base.run}
    executor.__class__ = type("Counted" + base.__name__, (base,), attributes)
    env = ClockEnv(40)
    outcome = run_episode(env, RandomClockPolicy(k), "Clock", 0, timing,
                          hold=lambda env, last: np.array([HOLD], np.float32),
                          executor=executor)
    assert not outcome.error, outcome.error
    return env.actions, outcome, calls[0]


@pytest.mark.parametrize("name", RUNS)
@pytest.mark.parametrize("d", [0, 1, 2, 5])
@pytest.mark.parametrize("k", [1, 3, 8])
def test_an_executors_run_sends_what_asking_it_every_step_sends(name, d, k):
    """A run (the next steps' commands handed over at once, so that the loop need not ask
    the executor every step) is a shortcut only: the same commands, sources, ages, calls,
    delays and counters as asking ``wants`` and ``action`` at every step."""
    fast, outcome, asked_fast = asked_or_run(name, d, k, asked=False)
    slow, reference, asked_slow = asked_or_run(name, d, k, asked=True)
    assert fast == slow
    for field in ("motion", "executor_stats", "delays", "steps_during_inference"):
        assert getattr(outcome, field) == getattr(reference, field), field
    assert len(outcome.latencies_s) == len(reference.latencies_s)
    assert asked_fast <= asked_slow


@pytest.mark.parametrize("name", RUNS)
def test_a_run_ends_where_a_varying_delay_brings_a_chunk(name):
    # delays of 1 to 5 steps, the estimate the maximum of the recent ones: future's chunk
    # then waits for its origin after its call is done (the executor's own bound)
    fast, outcome, _ = asked_or_run(name, "profile:p0=20,p100=100", 12, asked=False)
    slow, reference, _ = asked_or_run(name, "profile:p0=20,p100=100", 12, asked=True)
    assert fast == slow and outcome.delays == reference.delays
    assert outcome.motion == reference.motion


def test_the_loop_ends_a_run_at_the_arrival_of_the_call_in_flight():
    """An executor whose run overlooks its chunk in flight: the loop still ends the run at
    the step the call is ready (the contract's half that is the harness's)."""
    from reactvla_bench.executors.chunking import AsyncExecutor

    class Overlooking(AsyncExecutor):
        def _rows_until(self, t, end=None):
            pending, self._pending = self._pending, None
            try:
                return super()._rows_until(t, end)
            finally:
                self._pending = pending

    for d in (1, 2, 3):
        fast = asked_or_run("async:s=4", d, 8, asked=False, executor=Overlooking(s=4))
        slow = asked_or_run("async:s=4", d, 8, asked=True)
        assert fast[0] == slow[0], d


def test_a_subclass_that_changes_what_a_run_stands_for_is_asked_every_step():
    """An inherited run is used only where no class below it changes wants, action, emit,
    settle or accept (``runs_of``): the plug-in pause executor (its own wants) is asked
    every step; continue and future, which change accept and emit, declare async's run
    again (played both ways above); a wrapper that forwards attributes has none."""
    from toy_executor import PauseExecutor

    from reactvla_bench.executors import BUILTIN
    from reactvla_bench.executors.base import runs_of

    assert runs_of(PauseExecutor(pause=1)) is None
    having = {name for name, cls in BUILTIN.items() if runs_of(cls()) is not None}
    assert having == {"sync", "hold", "async", "continue", "rtc", "hard", "bid", "future"}
    assert runs_of(Recording(parse_executor("async").build())) is None


def test_runs_spare_the_loop_its_questions():
    # hold at d = 0, chunks of 8: asked once a chunk (at its call), not 8 times; async,
    # s = 3, d = 1: asked at the call and at the arrival, the third step runs; ensemble has
    # no runs: asked every step either way
    assert asked_or_run("hold", 0, 8, asked=False)[2] == 40 / 8
    assert asked_or_run("async:s=3", 1, 8, asked=False)[2] == 40 - 13
    assert asked_or_run("ensemble", 1, 8, asked=False)[2] == \
        asked_or_run("ensemble", 1, 8, asked=True)[2]


def test_kinetix_naive_async_executes_old_d_then_new_d_to_s():
    # H = 8, d = 2, s = 3 (eval_flow.py execute_chunk): calls every 3 steps, each cycle
    # old[3:5] ++ new[2:3]
    got = executed("async:s=3", "steps:2", 8, steps=12)
    assert got[:3] == [HOLD, HOLD, code(0, 2)]
    for call in (3, 6, 9):
        assert got[call:call + 3] == [code(call - 3, 3), code(call - 3, 4), code(call, 2)]


@pytest.mark.parametrize("name, schedule", [("rtc", "exp"), ("hard", "zeros")])
def test_rtc_and_hard_masking_guide_to_the_old_chunk_shifted_by_s(name, schedule):
    policy = ClockPolicy(8)
    executed(f"{name}:s=3", "steps:2", 8, steps=12, policy=policy)
    t, prefix, weights, _ = policy.guided[0]
    assert t == 3
    np.testing.assert_array_equal(prefix[:, 0], [code(0, j) for j in range(3, 8)])
    linear = np.array([1.0, 1.0, 3 / 4, 2 / 4, 1 / 4])  # start 2, end 5
    expected = {"exp": linear * np.expm1(linear) / (np.e - 1),
                "zeros": np.array([1.0, 1.0, 0.0, 0.0, 0.0])}[schedule]
    np.testing.assert_allclose(weights, expected, rtol=1e-6)
    np.testing.assert_allclose(weights, prefix_weights(2, 5, 5, schedule), rtol=1e-6)
    with pytest.raises(SettingError, match="takes no schedule"):
        Timing(executor="hard:schedule=exp")


def test_hard_masking_at_delay_0_makes_the_unguided_call():
    """At d_hat = 0 hard masking weighs no action of the prefix: the executor calls infer,
    not infer_guided, and executes what async executes; soft RTC still guides there."""
    for s in (1, 4):
        hard, soft = ClockPolicy(8), ClockPolicy(8)  # each records its episode's calls
        got = executed(f"hard:s={s}", "steps:0", 8, steps=12, policy=hard)
        assert got == executed(f"async:s={s}", "steps:0", 8, steps=12)
        executed(f"rtc:s={s}", "steps:0", 8, steps=12, policy=soft)
        assert hard.guided == [] and len(soft.guided) > 0, s


@pytest.mark.parametrize("name", ["async", "rtc", "hold"])
def test_a_call_whose_chunk_cannot_cover_its_share_is_infeasible(name):
    # feasible: d <= s (one call in flight) and d <= H - s (Kinetix's grid, eval_flow.py)
    h, s = 8, 5  # d = 4: the old chunk runs out one step before the new one arrives
    for d, infeasible in ((h - s, False), (h - s + 1, True)):
        _, outcome = played(f"{name}:s={s}", f"steps:{d}", StepPolicy(h), steps=60)
        assert (outcome.executor_stats["infeasible_calls"] > 0) == infeasible, (d, outcome)
        assert outcome.chunk_horizon == h
        assert outcome.executor_stats["execute_horizon"] == s


class Recording:
    """Wraps an executor: records the delay estimate at each call."""

    def __init__(self, inner):
        self.inner, self.estimates = inner, []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def wants(self, t, expected_delay):
        if self.inner.wants(t, expected_delay):
            self.estimates.append(expected_delay)
            return True
        return False


@pytest.mark.parametrize("estimate", ["max", "oracle"])
def test_the_executor_plans_with_the_maximum_of_recent_delays(estimate):
    from reactvla_bench.executors.chunking import AsyncExecutor

    recording = Recording(AsyncExecutor(s="d", estimate=estimate))
    env = ClockEnv(300)
    timing = Timing(executor=f"async:estimate={estimate},s=d",
                    latency="profile:p0=20,p100=100")
    outcome = run_episode(env, StepPolicy(12), "Clock", 0, timing,
                          hold=lambda env, last: np.array([HOLD], np.float32),
                          executor=recording)
    assert not outcome.error
    delays, estimates = outcome.delays, recording.estimates
    assert len(set(delays)) > 2 and len(estimates) == len(delays)
    if estimate == "oracle":
        assert estimates == delays
    else:
        assert estimates == [max(delays[max(0, k - 10):k], default=0)
                             for k in range(len(delays))]
        assert estimates != delays


def test_a_profile_file_charges_guided_executors_their_own_latency(tmp_path):
    path = tmp_path / "gpu.csv"
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["env_id", "policy", "seed", "cumulative_reward", "success", "steps",
                         "executor", "latency_ms_p50", "latency_ms_p95", "latency_ms_p99"])
        writer.writerow(["E", "flow", 0, 1, 1, 10, "async", 10, 15, 19])
        writer.writerow(["E", "flow", 0, 1, 1, 10, "rtc:s=4", 40, 45, 49])
    assert parse_latency(f"profile:{path}", "rtc").profiles[0][0][1] == 40.0
    assert parse_latency(f"profile:{path}", "async").profiles[0][0][1] == 10.0
    plain = tmp_path / "plain.csv"
    plain.write_text(path.read_text().rsplit("\n", 2)[0] + "\n")
    assert parse_latency(f"profile:{plain}", "ensemble").profiles[0][0][1] == 10.0
    for name in ("rtc", "hard"):
        with pytest.raises(SettingError, match=f"no rows of executor {name}"):
            parse_latency(f"profile:{plain}", name)
    assert parse_latency(f"profile:{plain}#executor=async", "rtc").profiles[0][0][1] == 10.0


def test_the_prefix_error_of_a_hand_made_episode():
    """Each call's chunk is the clock (action j = t + j) raised by half a unit more than
    the call before: over the delay, the new chunk and the one executed then differ by 0.5
    at every step, so the mean prefix distance is 0.5 (summed over the delay's 2 steps
    instead of averaged it would be 1; the first call has no chunk before it)."""

    class Raised(StepPolicy):
        def reset(self, task):
            self.calls = 0

        def infer(self, obs):
            self.calls += 1
            return super().infer(obs) + np.float32(0.5 * self.calls)

    _, outcome = played("async:s=4", "steps:2", Raised(8))
    assert outcome.executor_stats["prefix_error_mean"] == pytest.approx(0.5)


def test_the_executor_counters_of_hand_made_arrivals():
    """Three arrivals, worked by hand: (the chunk before, its origin, the new chunk's origin,
    the new chunk, the step it arrived at). The first overlaps the chunk before on steps
    2..3 (2 steps, distance 1 each), the second on step 6 alone (distance 3), the third's
    chunk before covered steps 5..8 and it arrived at 10: step 9 had none, infeasible, and
    its origin 9 leaves no overlap. Means per arrival: 1 and 3 (their own steps, not a
    neighbour's)."""
    executor = parse_executor("async").build()
    executor.reset()
    ones = np.ones((4, 2), np.float32)
    executor._arrivals = [
        (np.zeros((4, 2), np.float32), 0, 2, ones / np.sqrt(2), 4),
        (np.zeros((4, 2), np.float32), 3, 6, 3 * ones / np.sqrt(2), 7),
        (np.zeros((4, 2), np.float32), 5, 9, ones, 10),
    ]
    short, means = executor._measure()
    assert short == 1
    assert means == pytest.approx([1.0, 3.0])
    stats = executor.stats()
    assert stats["infeasible_calls"] == 1 and stats["prefix_error_mean"] == pytest.approx(2.0)


def test_the_motion_metrics_of_a_hand_made_episode():
    from reactvla_bench.motion import motion_metrics

    # 6 steps at 50 Hz: two held steps, a chunk from origin 0 (ages 2, 3), one from 3
    # (ages 1, 2); commands on two joints, the second left out
    commands = [np.array([0.0, 9]), np.array([0.0, 9]), np.array([1.0, 9]),
                np.array([2.0, 9]), np.array([4.0, 9]), np.array([5.0, 9])]
    sources = [-1, -1, 0, 0, 3, 3]
    ages = [0.0, 0.0, 2.0, 3.0, 1.0, 2.0]
    got = motion_metrics(commands, sources, ages, 0.02, joints=[0])
    assert got["hold_steps"] == 2 and got["hold_fraction"] == pytest.approx(2 / 6)
    assert got["effective_rate_hz"] == pytest.approx(2 / (6 * 0.02))  # 2 chunks in 0.12 s
    assert got["action_age_mean"] == pytest.approx(2.0)
    # the one boundary between chunks is at step 4: |4 - 2|; the first chunk's start after
    # the initial hold is no boundary
    assert got["boundary_jump_mean"] == got["boundary_jump_max"] == pytest.approx(2.0)
    # third differences of 0, 0, 1, 2, 4, 5: -1, 1, -2 over 0.02^3
    assert got["jerk_rms"] == pytest.approx(np.sqrt(6 / 3) / 0.02 ** 3)
    # a held step keeps its chunk: 0 -> (held) -> 3 is one boundary, measured at the change
    got = motion_metrics(commands[:4] + [np.array([2.0, 9]), np.array([7.0, 9])],
                         [-1, -1, 0, 0, -1, 3], [0, 0, 2, 3, 0, 2], 0.02, joints=[0])
    assert got["boundary_jump_max"] == pytest.approx(5.0) and got["hold_steps"] == 3


def test_the_motion_metrics_of_runs_as_the_harness_records_them():
    """The harness records a run of steps once (``motion.episode_commands``): the same
    7-step episode as per-step records and as runs gives the same commands and metrics,
    and a run's ages go up by one a step."""
    from reactvla_bench.motion import episode_commands, motion_metrics, run_metrics

    hold = np.array([0.0, 9], np.float32)
    first = np.array([[9, 9], [9, 9], [1.0, 9], [2.0, 9], [3.0, 9]], np.float32)  # origin 0
    second = np.array([[9, 9], [4.0, 9], [6.0, 9], [99, 99]], np.float32)  # origin 4
    # steps 0, 1 held; step 2 first[2] (age 2), a run of first[3:5] (ages 3, 4); step 5
    # second[1] (age 1), a run of one, second[2] (age 2): its block's last row not sent
    records = [(hold, 0, -1, 0.0), (hold, 0, -1, 0.0), (first[2], 0, 0, 2.0),
               (first[3:], 2, 0, 3.0), (second[1], 0, 4, 1.0), (second[2:], 1, 4, 2.0)]
    commands, runs = episode_commands(records)
    assert commands.tolist() == [[0, 9], [0, 9], [1, 9], [2, 9], [3, 9], [4, 9], [6, 9]]
    got = run_metrics(commands, runs, 0.02, joints=[0])
    assert got == motion_metrics(list(commands), [-1, -1, 0, 0, 0, 4, 4],
                                 [0, 0, 2, 3, 4, 1, 2], 0.02, joints=[0])
    assert got["hold_steps"] == 2
    assert got["action_age_mean"] == pytest.approx((2 + 3 + 4 + 1 + 2) / 5)
    assert got["effective_rate_hz"] == pytest.approx(2 / (7 * 0.02))
    assert got["boundary_jump_max"] == pytest.approx(1.0)  # |4 - 3| at step 5
    # commands that are not arrays of one size come back as a list, the metrics of
    # chunks still counted
    mixed, runs = episode_commands([(hold, 0, -1, 0.0), ({"grip": 1}, 0, 0, 0.0)])
    assert isinstance(mixed, list) and run_metrics(mixed, runs, 0.02)["hold_steps"] == 1


def test_the_sweep_grid_of_execution_horizons_and_its_infeasible_cells():
    from reactvla_bench.cli import horizon_cells

    # H = 8: s = max(1, d) .. H - d (Kinetix's grid, eval_flow.py main)
    assert horizon_cells(["all"], 0, 8) == [(str(s), s) for s in range(1, 9)]
    assert horizon_cells(["all"], 3, 8) == [(str(s), s) for s in range(3, 6)]
    assert horizon_cells(["all"], 5, 8) == []
    assert horizon_cells(["d", "H/2", "H-d", 3], 2, 8) == [("d", 2), ("4", 4), (None, 6),
                                                           ("3", 3)]


def test_a_sweep_skips_and_lists_its_infeasible_cells(tmp_path):
    out = tmp_path / "grid.csv"
    result = subprocess.run(
        [sys.executable, "-m", "reactvla_bench", "sweep", "--policy", "scripted",
         "--policy-kwargs", "chunk=4", "--env", "RoboIMI-Transfer-v1", "--episodes", "1",
         "--max-steps", "12", "--delay-steps", "0,2,3", "--execute-horizon", "d,2",
         "--chunk-horizon", "4", "--executor", "async", "--out", str(out)],
        capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    with open(out, newline="") as handle:
        cells = {(row["executor"], row["latency_model"]) for row in csv.DictReader(handle)}
    # d = 3 > H - s for s = 3 (d) and d > s = 2: both skipped; d = 2, s = 2 is feasible
    assert cells == {("async:s=d", "steps:0"), ("async:s=2", "steps:0"),
                     ("async:s=d", "steps:2"), ("async:s=2", "steps:2")}
    assert "skipped: async:s=d at steps:3; async:s=2 at steps:3" in result.stderr


def test_the_ensemble_merges_actions_of_any_shape():
    """Chunks of (2, 3) actions: the weighted mean of the live chunks' actions for the step,
    element by element (weights exp(-m i), oldest first), as float32."""
    from reactvla_bench.executors.chunking import EnsembleExecutor, ensemble_weights

    executor = EnsembleExecutor()
    executor.reset()
    chunks = [np.arange(24, dtype=np.float32).reshape(4, 2, 3) + 100 * i for i in range(3)]
    for origin, chunk in enumerate(chunks):  # arriving at once, computed at steps 0, 1, 2
        executor.receive(chunk, origin, 0)
        executor.settle(origin)
    got = executor.action(2)
    weights = ensemble_weights(3)
    expected = sum(w * chunk[2 - origin] for origin, (w, chunk) in
                   enumerate(zip(weights, chunks, strict=True)))
    assert got.shape == (2, 3) and got.dtype == np.float32
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    assert executor.source == 2 and executor.age == pytest.approx(weights @ [2, 1, 0])
