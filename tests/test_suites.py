"""The suite contract: a suite from another distribution plugs in with no harness change,
the harness knows no suite by name, each suite's hold action holds the robot still, results
of the previous version resume, and the layering of the harness holds."""

from __future__ import annotations

import csv
import re
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from harness_policies import NudgeThenWait
from test_run_cli import cli

from reactvla_bench.evaluate import RunConfig, evaluate
from reactvla_bench.harness import Timing, run_episode
from reactvla_bench.results import COLUMNS, TIMING_COLUMNS, read_rows
from reactvla_bench.suites import zero_order_hold

HERE = Path(__file__).parent
ROOT = HERE.parent
PACKAGE = ROOT / "reactvla_bench"


def toy_site(tmp_path: Path) -> str:
    """A distribution, ``toy-suite``, whose only content is an entry point in
    ``reactvla_bench.suites`` (its module, toy_suite.py, is on the tests' path)."""
    dist = tmp_path / "site" / "toy_suite-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-suite\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[reactvla_bench.suites]\ntoy = toy_suite:ToySuite\n")
    return str(tmp_path / "site")


def test_a_suite_from_another_distribution_plugs_in(tmp_path):
    site = toy_site(tmp_path)
    listed = cli("list", extra_path=site)
    assert listed.returncode == 0, listed.stderr
    assert "Toy-Dial-v0" in listed.stdout and "[toy]" in listed.stdout

    out = tmp_path / "toy.csv"
    # 100 ms control period, 250 ms latency: every call lets 3 steps pass on the hold action.
    run = cli("run", "--policy", "random", "--env", "Toy-Dial-v0", "--workers", "2",
              "--timing", "simulated", "--latency-ms", "250", "--out", str(out),
              extra_path=site)
    assert run.returncode == 0, run.stderr
    assert "Toy-Dial-v0: 2 tasks, 4 episodes" in run.stdout
    rows = read_rows(out)
    # The toy's own plan: 2 tasks x 2 episodes, seed 100 (task + 1) + 7 i, state i mod 3.
    assert sorted((r["task_id"], r["episode"], r["seed"], r["init_state_id"], r["protocol"])
                  for r in rows) == [("0", "0", "100", "0", "toy"), ("0", "1", "107", "1", "toy"),
                                     ("1", "0", "200", "0", "toy"), ("1", "1", "207", "1", "toy")]
    for row in rows:
        assert row["error"] == "" and row["steps"] == "12"
        held = int(row["steps_during_inference"])
        assert held >= 3
        # The env rewards exactly the toy suite's hold action: every held step, no other.
        assert float(row["cumulative_reward"]) == held

    board = cli("leaderboard", str(out), extra_path=site)
    assert board.returncode == 0, board.stderr
    assert "| Method | Dial Holds | Slider Holds | Latency (ms) |" in board.stdout
    only = cli("leaderboard", str(out), "--table", "toy", extra_path=site)
    assert only.returncode == 0 and "Dial Holds" in only.stdout


# ------------------------------------------------------------------ the harness is generic

HARNESS_MODULES = ["cli.py", "config.py", "plan.py", "build.py", "workers.py", "harness.py",
                   "recording.py", "evaluate.py", "results.py", "summary.py", "leaderboard.py",
                   "registry.py", "suites.py", "gymnasium_suite.py", "errors.py", "stats.py",
                   "serving/server.py", "serving/wire.py", "serving/launch.py",
                   "serving/batching.py", "serving/shared.py", "serving/accept.py",
                   "ray_backend.py",
                   "executors/base.py", "executors/chunking.py", "executors/rtc.py",
                   "executors/bid.py", "executors/future.py", "motion.py",
                   "latency.py", "reactivity.py", "compare.py", "convergence.py",
                   "lockstep.py"]


@pytest.mark.parametrize("module", HARNESS_MODULES)
def test_the_harness_never_names_a_suite(module):
    text = (PACKAGE / module).read_text()
    found = [f"{number}: {line.strip()}" for number, line in enumerate(text.splitlines(), 1)
             if re.search("libero", line, re.IGNORECASE)]
    assert not found, f"{module} names LIBERO:\n" + "\n".join(found)


def test_every_harness_module_is_checked():
    modules = {str(path.relative_to(PACKAGE)) for path in PACKAGE.rglob("*.py")
               if path.name != "__init__.py" and path.relative_to(PACKAGE).parts[0] not in (
                   "envs", "policies")}
    # Modules outside the harness proper: the data formats of demonstrations.
    assert modules - set(HARNESS_MODULES) <= {"demos.py", "collect.py", "__main__.py"}


def test_the_layering_contract_holds():
    """import-linter's contracts in pyproject.toml: the layers of the harness and the
    suites' independence from it."""
    code = ("import sys; from importlinter.cli import lint_imports; "
            "sys.exit(lint_imports(config_filename=sys.argv[1], no_cache=True, no_logo=True))")
    result = subprocess.run([sys.executable, "-c", code, str(ROOT / "pyproject.toml")],
                            cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


# ------------------------------------------------------------------------- hold actions

def nudge_then_wait(env_id: str, hold, size: float, repeat: int, **env_kwargs):
    """The policy's log of one episode: one large move, then calls of 200 ms each."""
    env = gym.make(env_id, obs_mode="state", **env_kwargs)
    policy = NudgeThenWait(size=size, repeat=repeat)
    try:
        outcome = run_episode(env, policy, env_id, 0, Timing("simulated", latency_ms=200.0),
                              hold=hold)
    finally:
        env.close()
    assert outcome.error == ""
    return policy.events


def drift_during_second_call(events, position) -> float:
    """How far ``position(state)`` moves, from the moment of the second call to the end of
    its delay, at the most."""
    call = next(i for i, event in enumerate(events)
                if event["kind"] == "infer" and event["call"] == 2)
    start = position(np.asarray(events[call - 1]["state"]))
    delay = []
    for event in events[call + 1:]:
        if event["kind"] != "obs":
            break
        delay.append(position(np.asarray(event["state"])))
    assert len(delay) >= 4, "200 ms of delay is 4 control steps at 20 Hz, 10 at 50 Hz"
    return max(float(np.linalg.norm(p - start)) for p in delay)


def test_roboimi_holds_its_joints_while_the_policy_thinks():
    def joints(state):
        return state[np.r_[0:7, 8:15]]  # the arm joints (rad), without the grippers

    # 0.3 rad on every joint, held for 2 s so the arm has arrived, then 200 ms calls.
    for hold in (None, zero_order_hold):  # the suite's hold, and repeating the last action
        events = nudge_then_wait("RoboIMI-Transfer-v0", hold, size=0.3, repeat=100,
                                 max_episode_steps=130)
        assert drift_during_second_call(events, joints) < 1e-3  # rad: the targets are held


def test_libero_holds_still_while_the_policy_thinks():
    pytest.importorskip("libero.libero", reason="needs the libero extra")
    # A delta of 0.1 (5 mm in one 50 ms step, 10 cm/s), then 200 ms calls: 4 control steps
    # of delay each. The arm keeps a little of its speed after the command (about 0.5 mm).
    # The move is a chunk of 5: the hold executor runs a chunk from its action d = 4, the
    # one meant for the step it arrives at, so its last action is the one executed.
    events = nudge_then_wait("LIBERO-Spatial-v0", None, size=0.1, repeat=5, max_steps=14)
    held = drift_during_second_call(events, lambda state: state[:3])
    assert held < 1e-3  # m
    # The old behaviour, repeating the last action, moves the arm on by the delta each step.
    drifting = nudge_then_wait("LIBERO-Spatial-v0", zero_order_hold, size=0.1, repeat=5,
                               max_steps=14)
    assert drift_during_second_call(drifting, lambda state: state[:3]) > 2e-3


# --------------------------------------------------------------- the previous version's rows

PREVIOUS = HERE / "data" / "results_v0_1_0_roboimi.csv"  # written by 4d89bbd, see its README


def test_results_of_the_previous_version_resume_unchanged(tmp_path):
    """The sync rows the previous version wrote are found by a resumed run (nothing
    replayed), and playing the same episodes again gives the same values in every measured
    column. Its simulated rows are executor version 1: a run of version 2 plays those
    episodes again beside them, and the old rows stay."""
    old = read_rows(PREVIOUS)
    path = tmp_path / "old.csv"
    shutil.copy(PREVIOUS, path)
    runs = [  # the commands that wrote the file (data/README.md)
        dict(policy="scripted", env_id="RoboIMI-Transfer-v0", episodes=3, max_steps=400),
        dict(policy="random", env_id="RoboIMI-PegSocket-v0", episodes=2, max_steps=100, seed=5),
        dict(policy="scripted", env_id="RoboIMI-Transfer-v0", episodes=2, max_steps=400,
             policy_kwargs={"chunk": 10},
             timing=Timing("simulated", latency_ms=60.0, continue_chunk=True)),
        dict(policy="scripted", env_id="RoboIMI-PegSocket-v0", episodes=2, max_steps=300,
             seed=5, policy_kwargs={"chunk": 5}, timing=Timing("simulated", latency_ms=100.0)),
    ]
    for settings in runs[:2]:
        report = evaluate(RunConfig(out=str(path), **settings))
        assert report.played == 0, f"previous rows not found for {settings}"
    assert path.read_bytes() == PREVIOUS.read_bytes()  # untouched
    for settings in runs[2:]:
        report = evaluate(RunConfig(out=str(path), **settings))
        assert report.played == settings["episodes"], settings
    both = read_rows(path)
    assert [r["executor_version"] for r in both].count("1") == 4  # the old ones, kept
    assert [r["executor_version"] for r in both].count("2") == 4

    fresh = tmp_path / "fresh.csv"
    for settings in runs:
        evaluate(RunConfig(out=str(fresh), **settings))
    volatile = TIMING_COLUMNS | {"git_commit", "host", "package_version", "torch_version",
                                 "python_version", "mujoco_version"} | ADDED_SINCE
    new = read_rows(fresh)
    assert len(new) == len(old) == 9
    before_sync = [r for r in old if r["timing_mode"] == "sync"]
    after_sync = [r for r in new if r["timing_mode"] == "sync"]
    assert len(before_sync) == 5
    for before, after in zip(before_sync, after_sync, strict=True):
        for column in COLUMNS:
            if column not in volatile:
                assert after[column] == before[column], (column, before["seed"])
    # the continue executor is version 1's, unchanged: its rows repeat too
    before_continue = [r for r in old if r["executor"] == "continue"]
    after_continue = [r for r in new if r["executor"] == "continue"]
    for before, after in zip(before_continue, after_continue, strict=True):
        for column in COLUMNS:
            if column not in volatile:
                assert after[column] == before[column], (column, before["seed"])


# columns this version writes that the previous one did not
ADDED_SINCE = {"reference", "normalised_return", "steps_to_max_reward", "term_steps",
               "executor", "latency_model", "queue_ms_mean", "server_batch_mean",
               "executor_version", "delay_mean", "delay_max", "execute_horizon",
               "chunk_horizon", "infeasible_calls", "disturbance", "disturbance_step",
               "hold_steps", "hold_fraction", "effective_rate_hz", "action_age_mean",
               "boundary_jump_mean", "boundary_jump_max", "jerk_rms", "prefix_error_mean",
               "reaction_steps", "reacted", "training"}


def test_the_previous_file_has_this_versions_columns_but_the_added_ones():
    with open(PREVIOUS, newline="") as handle:
        assert next(csv.reader(handle)) == [c for c in COLUMNS if c not in ADDED_SINCE]


def test_a_suite_with_its_own_reaction_time_measures_it_by_default():
    """reacts_to: True wherever a suite overrides reaction_steps (a plugin that predates
    reacts_to keeps its reaction times), False for the base's (unknown, not never)."""
    from reactvla_bench.suites import Suite

    class Timed(Suite):
        def reaction_steps(self, env, disturbance, commands, step):
            return 3

    jump = {"kind": "jump"}
    assert Timed.reacts_to(Timed.__new__(Timed), jump)
    assert not Suite.reacts_to(Suite.__new__(Suite), jump)
