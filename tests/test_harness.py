"""The evaluation harness: faults become rows, workers and resume change nothing, the two
timing modes behave as specified."""

from __future__ import annotations

import csv

import gymnasium as gym
import numpy as np
import pytest

from reactvla_bench.evaluate import RunConfig, evaluate
from reactvla_bench.harness import PolicyFault, Timing, check_chunk
from reactvla_bench.results import COLUMNS, TIMING_COLUMNS
from reactvla_bench.stats import percentiles_ms, wilson_interval

# Columns that legitimately differ between two runs of the same episodes.
VOLATILE = TIMING_COLUMNS | {"git_commit", "host"}


def measured(rows):
    return {row["seed"]: {k: v for k, v in row.items() if k not in VOLATILE} for row in rows}


def run(tmp_path, name="r.csv", **kwargs):
    kwargs.setdefault("env_id", "RoboIMI-Transfer-v0")
    kwargs.setdefault("policy", "scripted")
    kwargs.setdefault("max_steps", 120)
    kwargs.setdefault("episodes", 3)
    return evaluate(RunConfig(out=str(tmp_path / name), **kwargs))


def test_rows_have_the_design_columns(tmp_path):
    report = run(tmp_path, episodes=2)
    with open(tmp_path / "r.csv", newline="") as handle:
        header = next(csv.reader(handle))
    assert header == COLUMNS
    design = ("env_id, policy, checkpoint, episode, seed, cumulative_reward, max_reward, "
              "success, steps, steps_to_success, inference_calls, latency_ms_mean, "
              "latency_ms_p50, latency_ms_p95, latency_ms_p99, env_step_ms_mean, wall_s, "
              "timing_mode, error").split(", ")
    assert header[: len(design)] == design
    for provenance in ("package_version", "git_commit", "mujoco_version", "torch_version",
                       "python_version", "device", "host"):
        assert provenance in header
    row = report.rows[0]
    assert row["steps"] == "120" and row["inference_calls"] == "120"
    assert row["mujoco_version"] and row["python_version"]
    assert [r["seed"] for r in report.rows] == ["0", "1"]


def test_workers_do_not_change_results(tmp_path):
    one = run(tmp_path, "one.csv", episodes=4, workers=1)
    two = run(tmp_path, "two.csv", episodes=4, workers=2)
    assert measured(one.rows) == measured(two.rows)
    assert len(two.rows) == 4


@pytest.mark.parametrize("policy, message", [
    ("harness_policies:RaisingPolicy", "policy.infer raised RuntimeError: boom"),
    ("harness_policies:NaNPolicy", "non-finite"),
    ("harness_policies:WrongShapePolicy", "shape (1, 3)"),
    ("harness_policies:ResetRaisingPolicy", "policy.reset raised ValueError"),
    ("harness_policies:ObserveRaisingPolicy", "policy.observe raised KeyError"),
])
def test_policy_faults_are_rows_and_the_run_goes_on(tmp_path, policy, message):
    report = run(tmp_path, policy=policy, episodes=4, max_steps=30)
    assert len(report.rows) == 4  # every episode has its row
    failed = [row for row in report.rows if row["error"]]
    assert failed, "the fault must be recorded"
    for row in failed:
        assert message in row["error"]
        assert row["success"] == "0"
    if policy.endswith("RaisingPolicy") and "Reset" not in policy:  # infer and observe
        assert [row["seed"] for row in failed] == ["1", "3"]  # odd seeds only
        assert all(row["error"] == "" for row in report.rows if row["seed"] in ("0", "2"))


def test_faults_in_workers_are_rows_too(tmp_path):
    report = run(tmp_path, policy="harness_policies:RaisingPolicy", episodes=4, workers=2,
                 max_steps=30)
    assert sorted(row["seed"] for row in report.rows if row["error"]) == ["1", "3"]


def test_resume_skips_finished_episodes(tmp_path):
    first = run(tmp_path, episodes=2)
    assert first.played == 2
    second = run(tmp_path, episodes=4)
    assert second.played == 2 and len(second.rows) == 4
    third = run(tmp_path, episodes=4)
    assert third.played == 0
    # Another setting is another result: nothing is skipped.
    other = run(tmp_path, episodes=1, timing=Timing("simulated", latency_ms=40.0))
    assert other.played == 1


def test_partial_last_line_is_dropped_on_resume(tmp_path):
    run(tmp_path, episodes=2)
    path = tmp_path / "r.csv"
    text = path.read_text()
    path.write_text(text + text.splitlines()[-1][:25])  # a row cut short by a crash
    report = run(tmp_path, episodes=3)
    assert report.played == 1 and len(report.rows) == 3
    assert path.read_text().endswith("\n")


def test_simulated_at_zero_latency_equals_sync(tmp_path):
    sync = run(tmp_path, "sync.csv", episodes=2, max_steps=300)
    zero = run(tmp_path, "zero.csv", episodes=2, max_steps=300,
               timing=Timing("simulated", latency_ms=0.0))
    for a, b in zip(sync.rows, zero.rows, strict=True):
        for column in ("cumulative_reward", "success", "steps", "steps_to_success",
                       "inference_calls", "max_reward"):
            assert a[column] == b[column], column
        assert b["steps_during_inference"] == "0"


def test_a_slower_policy_loses_reward_in_simulated_timing(tmp_path):
    rewards = {}
    for latency in (0.0, 100.0, 400.0):
        report = run(tmp_path, f"lat{latency}.csv", episodes=1, max_steps=600,
                     policy_kwargs={"chunk": 10}, timing=Timing("simulated", latency_ms=latency))
        row = report.rows[0]
        rewards[latency] = float(row["cumulative_reward"])
        # Each call lets ceil(latency / 20 ms) control steps pass before its chunk starts.
        lost, calls = int(row["steps_during_inference"]), int(row["inference_calls"])
        per_call = int(np.ceil(latency / 20.0))
        assert per_call * (calls - 1) <= lost <= per_call * calls
    assert rewards[0.0] > rewards[100.0] > rewards[400.0]


def test_fixed_latency_is_deterministic(tmp_path):
    timing = Timing("simulated", latency_ms=60.0, continue_chunk=True)
    a = run(tmp_path, "a.csv", episodes=2, timing=timing, policy_kwargs={"chunk": 10})
    b = run(tmp_path, "b.csv", episodes=2, timing=timing, policy_kwargs={"chunk": 10})
    assert measured(a.rows) == measured(b.rows)
    assert int(a.rows[0]["steps_during_inference"]) > 0


def test_measured_latency_of_a_really_slow_policy_costs_reward(tmp_path):
    """Sleeping 60 ms a call (3 control steps) with measured latency loses reward. The
    reference is the same policy at 0 ms (a fixed model): its own compute time, measured,
    would depend on the machine's load."""
    common = dict(episodes=1, max_steps=300, policy="harness_policies:SleepyScripted")
    fast = run(tmp_path, "fast.csv", policy_kwargs={"chunk": 10},
               timing=Timing("simulated", latency_ms=0.0), **common)
    slow = run(tmp_path, "slow.csv", policy_kwargs={"chunk": 10, "delay_ms": 60.0},
               timing=Timing("simulated"), **common)
    assert float(slow.rows[0]["latency_ms_p50"]) >= 60.0
    assert int(slow.rows[0]["steps_during_inference"]) >= 3 * int(slow.rows[0]["inference_calls"])
    assert float(slow.rows[0]["cumulative_reward"]) < float(fast.rows[0]["cumulative_reward"])


def test_check_chunk():
    assert check_chunk(np.zeros(16), (16,)).shape == (1, 16)
    assert check_chunk(np.zeros((5, 16)), (16,)).shape == (5, 16)
    for bad in (np.zeros((0, 16)), np.zeros((2, 15)), np.zeros((1, 1, 16)), "text"):
        with pytest.raises(PolicyFault):
            check_chunk(bad, (16,))
    with pytest.raises(PolicyFault, match="non-finite"):
        check_chunk(np.full((1, 16), np.inf), (16,))
    # the float32 fast path (a sum over the buffer) and the other one (a view that is not
    # C-contiguous, float64 converted) both find a single NaN or infinity
    strided = np.zeros((3, 32), np.float32)[:, ::2]
    strided[1, 5] = np.nan
    lone = np.zeros((3, 16), np.float32)
    lone[2, 15] = -np.inf
    for bad in (strided, lone, np.asfortranarray(lone), lone.astype(np.float64)):
        with pytest.raises(PolicyFault, match="non-finite"):
            check_chunk(bad, (16,))
    # large finite values are actions, not overflow
    huge = np.full((4, 16), np.finfo(np.float32).max, np.float32)
    assert check_chunk(huge, (16,)) is huge


def test_latency_statistics_leave_out_warmup_calls():
    latencies = [1.0, 1.0, 1.0] + [0.010] * 97  # seconds: three slow warm-up calls
    with_warmup = percentiles_ms(latencies, warmup=3)
    assert with_warmup["p99"] == pytest.approx(10.0)
    assert with_warmup["mean"] == pytest.approx(10.0)
    without = percentiles_ms(latencies, warmup=0)
    assert without["p99"] > 100.0
    assert percentiles_ms([0.5], warmup=3)["mean"] == pytest.approx(500.0)  # too few: keep


def test_wilson_interval():
    low, high = wilson_interval(20, 20)
    assert high == 1.0 and 0.83 < low < 0.84  # the classic 20/20 lower bound, 0.839
    low, high = wilson_interval(10, 20)
    assert low == pytest.approx(0.299, abs=1e-3) and high == pytest.approx(0.701, abs=1e-3)


def test_hold_random_and_replay_policies(tmp_path):
    from reactvla_bench.collect import collect

    hold = run(tmp_path, "hold.csv", policy="hold", episodes=1, max_steps=50)
    assert float(hold.rows[0]["cumulative_reward"]) == 0.0
    rand = run(tmp_path, "rand.csv", policy="random", episodes=2, max_steps=50)
    again = run(tmp_path, "rand2.csv", policy="random", episodes=2, max_steps=50)
    assert measured(rand.rows) == measured(again.rows)
    demos = tmp_path / "demos.hdf5"
    collect("RoboIMI-Transfer-v0", 1, demos, seed=3, env_kwargs={"max_episode_steps": 250,
                                                                  "image_size": 16},
            progress=False)
    replay = run(tmp_path, "replay.csv", policy="replay", checkpoint=str(demos),
                 episodes=1, seed=3, max_steps=250)
    scripted = run(tmp_path, "scripted.csv", episodes=1, seed=3, max_steps=250)
    assert replay.rows[0]["cumulative_reward"] == scripted.rows[0]["cumulative_reward"]
    assert replay.rows[0]["success"] == "1"
    assert replay.rows[0]["checkpoint_digest"]
    # in chunks of ten: the same plan in a tenth of the calls
    chunked = run(tmp_path, "chunked.csv", policy="replay", checkpoint=str(demos),
                  episodes=1, seed=3, max_steps=250, policy_kwargs={"chunk": 10})
    assert chunked.rows[0]["cumulative_reward"] == scripted.rows[0]["cumulative_reward"]
    assert chunked.rows[0]["inference_calls"] == "25"


class _Blinking(gym.Env):
    """Succeeds at step 3 only: success at some step, but not at the end."""

    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    metadata = {"render_fps": 10}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(2, np.float32), 0.0, False, self.t == 6, {"is_success": self.t == 3}


def test_success_at_some_step_and_at_the_end_are_both_recorded():
    from reactvla_bench.harness import run_episode
    from reactvla_bench.policies.simple import RandomPolicy

    outcome = run_episode(_Blinking(), RandomPolicy(), "blinking", 0, Timing())
    assert outcome.success and outcome.steps_to_success == 3
    assert not outcome.success_at_end and outcome.steps == 6


class _Staged(gym.Env):
    """Reward terms that change in runs, in one dict reused and changed in place from step
    to step (as an env may), with a step that has none and one whose values are arrays."""

    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    metadata = {"render_fps": 10}
    STAGES = [1, 1, 1, 2, 2, 0, 2, None, 3, "arrays", 3, 3]

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.terms = 0, {}
        return np.zeros(2, np.float32), {}

    def step(self, action):
        stage = self.STAGES[self.t]
        self.t += 1
        self.terms.clear()
        if stage == "arrays":
            self.terms.update(stage=3, grip=np.ones(2))
        elif stage is not None:
            self.terms.update(stage=stage, touch=int(stage >= 2))
        done = self.t == len(self.STAGES)
        return np.zeros(2, np.float32), 0.0, False, done, {"reward_terms": self.terms}


def test_reward_terms_are_counted_step_by_step_whatever_the_env_does_with_its_dict():
    """The harness counts the terms by runs of equal steps; the counts are those of each
    step counted on its own, the last run included, and an episode cut short by a fault
    counts the steps it played."""
    from reactvla_bench.harness import count_terms, run_episode
    from reactvla_bench.policies.simple import RandomPolicy

    def by_step(stages):
        counts = {}
        for stage in stages:
            if stage == "arrays":
                count_terms(counts, {"stage": 3, "grip": np.ones(2)})
            elif stage is not None:
                count_terms(counts, {"stage": stage, "touch": int(stage >= 2)})
        return counts

    outcome = run_episode(_Staged(), RandomPolicy(), "staged", 0, Timing())
    assert not outcome.error and outcome.steps == len(_Staged.STAGES)
    assert outcome.term_steps == by_step(_Staged.STAGES) == {
        "stage 1": 3, "stage 2": 3, "stage 3": 4, "touch": 6}

    class Failing(RandomPolicy):  # raises at its 6th call: five steps played
        calls = 0

        def infer(self, obs):
            self.calls += 1
            if self.calls == 6:
                raise RuntimeError("boom")
            return super().infer(obs)

    cut = run_episode(_Staged(), Failing(), "staged", 0, Timing())
    assert "boom" in cut.error and cut.steps == 5
    assert cut.term_steps == by_step(_Staged.STAGES[:5])


def test_the_policy_is_told_the_env_state_layout_its_env_reports():
    """reset's info["env_state_layout"] reaches the policy in TaskSpec.extras (LIBERO's
    expert reads its objects there); an env that says nothing gives empty extras."""
    from reactvla_bench.harness import run_episode
    from reactvla_bench.policies.simple import RandomPolicy

    layout = {"bowl_pos": [0, 3]}

    class Laid(_Blinking):
        def reset(self, *, seed=None, options=None):
            obs, _ = super().reset(seed=seed)
            return obs, {"env_state_layout": layout, "other": 1}

    class Told(RandomPolicy):
        def reset(self, task):
            super().reset(task)
            self.extras = task.extras

    told = Told()
    run_episode(Laid(), told, "laid", 0, Timing())
    assert told.extras == {"env_state_layout": layout}
    run_episode(_Blinking(), told, "blinking", 0, Timing())
    assert told.extras == {}


def test_a_replayed_chunk_is_the_recording_from_its_call_on(tmp_path):
    import h5py

    from reactvla_bench.policies.base import TaskSpec
    from reactvla_bench.policies.simple import ReplayPolicy

    path = tmp_path / "demos.hdf5"
    with h5py.File(path, "w") as file:
        group = file.create_group("data").create_group("demo_0")
        group.create_dataset("actions", data=np.arange(30, dtype=np.float32)[:, None])
        group.attrs["seed"] = 4
    space = gym.spaces.Box(-100, 100, (1,), np.float32)
    policy = ReplayPolicy(str(path), chunk=10)

    def calls(steps):
        policy.reset(TaskSpec("X", "", space, space, 10.0, 4))
        seen, chunks = -1, []
        for t in steps:
            while seen < t:
                policy.observe({})
                seen += 1
            chunks.append(policy.infer({})[:, 0].tolist())
        return chunks

    assert calls([0, 10]) == [list(range(10)), list(range(10, 20))]  # sync
    assert calls([0, 7])[1] == list(range(7, 17))  # async: the overlap again
    assert calls([0, 14])[1] == list(range(10, 20))  # hold: resumes where it stopped
    assert calls([0, 10, 20, 30])[3] == [29] * 10  # past the end: the last action


class _Recording(gym.Env):
    """Records every action it is sent; ends after 9 steps."""

    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-10, 10, (2,), np.float32)
    metadata = {"render_fps": 50}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.sent = []
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.sent.append(float(action[0]))
        return np.zeros(2, np.float32), 0.0, False, len(self.sent) == 9, {}


def test_a_held_step_repeats_the_last_command_sent():
    """The default hold is a zero-order hold: while the policy thinks, the robot is sent
    the command of the step before (zeros before the first)."""
    from reactvla_bench.harness import run_episode

    class Counting:  # a chunk of four actions, each the call's number
        calls = 0

        def reset(self, task):
            pass

        def infer(self, obs):
            self.calls += 1
            return np.full((4, 2), float(self.calls), np.float32)

    env = _Recording()
    outcome = run_episode(env, Counting(), "recording", 0,
                          Timing(executor="hold", latency="steps:2"))
    assert not outcome.error
    # calls at steps 0, 4 and 8, each ready two steps later (held meanwhile), then the
    # chunk's actions meant for the two steps left of it
    assert env.sent == [0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0]
