"""The product as a user meets it: runs that exit, errors that say what to do, leaderboards
that keep configurations apart."""

from __future__ import annotations

import subprocess
import sys
import time

from servers import serve_in_subprocess, stop
from test_run_cli import cli, cli_env, command

from reactvla_bench import leaderboard
from reactvla_bench.results import MEASURED, ResultsFile, read_rows

ENV = "RoboIMI-Transfer-v0"
BASE = ["run", "--policy", "scripted", "--env", ENV]


def one_line(result, *needles):
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_a_remote_run_with_one_worker_exits(tmp_path):
    process, url = serve_in_subprocess("--policy", "scripted")
    try:
        started = time.monotonic()
        run = subprocess.run(command("run", "--policy", "remote", "--policy-kwargs",
                                     f"url={url}", "--env", ENV, "--episodes", "1",
                                     "--max-steps", "100", "--out", str(tmp_path / "r.csv")),
                             env=cli_env(), capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, run.stderr
        assert time.monotonic() - started < 120
        assert "1 episode played" in run.stdout
    finally:
        stop(process)


def test_random_takes_a_discrete_action_space(tmp_path):
    out = tmp_path / "r.csv"
    result = cli("run", "--policy", "random", "--env", "CartPole-v1", "--episodes", "2",
                 "--out", str(out))
    assert result.returncode == 0, result.stderr
    rows = read_rows(out)
    assert all(row["error"] == "" and float(row["cumulative_reward"]) > 0 for row in rows)
    again = tmp_path / "again.csv"
    assert cli("run", "--policy", "random", "--env", "CartPole-v1", "--episodes", "2",
               "--out", str(again)).returncode == 0
    assert [r["cumulative_reward"] for r in read_rows(again)] == [
        r["cumulative_reward"] for r in rows]  # seeded


def test_a_policy_beside_you_is_found(tmp_path):
    (tmp_path / "mymodule.py").write_text(
        "from reactvla_bench.policies.simple import HoldPolicy\n"
        "def factory(checkpoint=None):\n    return HoldPolicy()\n")
    result = subprocess.run([sys.executable, "-c",
                             "import sys; from reactvla_bench.cli import main; sys.exit(main())",
                             "run", "--policy", "mymodule:factory", "--env", ENV,
                             "--episodes", "1", "--max-steps", "20", "--workers", "2",
                             "--out", "r.csv"], cwd=tmp_path, capture_output=True, text=True,
                            timeout=300, env=cli_env())
    assert result.returncode == 0, result.stderr
    assert len(read_rows(tmp_path / "r.csv")) == 1


def test_errors_say_what_to_do(tmp_path):
    out = str(tmp_path / "r.csv")
    one_line(cli(*BASE, "--out", out, "--env-kwargs", "obs_mod=state"),
             "did you mean 'obs_mode'?")
    one_line(cli(*BASE, "--out", out, "--env-kwargs", "image_size=(64,64"),
             "not a valid Python literal")
    one_line(cli(*BASE, "--out", out, "--policy-kwargs", "chunck=10"),
             "did you mean 'chunk'?", "it takes chunk")
    assert cli(*BASE, "--episodes", "1", "--max-steps", "20", "--out", out).returncode == 0
    one_line(cli("leaderboard", out, "--out", str(tmp_path / "board.png")), "--plot")
    one_line(cli("leaderboard", str(tmp_path / "r.csv.missing")), "does not exist")


def test_a_file_of_the_documented_columns_alone_is_read(tmp_path):
    path = tmp_path / "mine.csv"
    values = {"env_id": ENV, "policy": "mine", "checkpoint": "", "episode": "0", "seed": "0",
              "cumulative_reward": "3.5", "max_reward": "1", "success": "1", "steps": "10",
              "steps_to_success": "4", "inference_calls": "10", "latency_ms_mean": "2.0",
              "latency_ms_p50": "2", "latency_ms_p95": "3", "latency_ms_p99": "3",
              "env_step_ms_mean": "1", "wall_s": "0.1", "timing_mode": "sync", "error": ""}
    path.write_text(",".join(MEASURED) + "\n" + ",".join(values[c] for c in MEASURED) + "\n")
    board = cli("leaderboard", str(path), "--table", "runs")
    assert board.returncode == 0, board.stderr
    assert "| mine | RoboIMI-Transfer-v0 | 1 | 3.50 |" in board.stdout
    missing = tmp_path / "missing.csv"
    missing.write_text("env_id,policy,seed\nRoboIMI-Transfer-v0,mine,0\n")
    one_line(cli("leaderboard", str(missing)), "lacks the required columns",
             "cumulative_reward")


def test_two_configurations_in_one_file_are_two_entries(tmp_path):
    out = tmp_path / "r.csv"
    assert cli(*BASE, "--episodes", "2", "--max-steps", "300", "--out", str(out)).returncode == 0
    assert cli(*BASE, "--episodes", "1", "--max-steps", "50", "--out", str(out)).returncode == 0
    # scripted declares the reference trait: its rows say so, and the leaderboard marks it
    assert {row["reference"] for row in ResultsFile(out).rows()} == {"1"}
    aggs = leaderboard.load([out])
    assert all(a.reference for a in aggs)
    assert sorted((a.method, a.episodes) for a in aggs) == [
        ("scripted [300 steps]", 2), ("scripted [50 steps]", 1)]
    results = ResultsFile(tmp_path / "kw.csv")
    for kwargs in ('{"obs_mode": "state"}', '{}'):
        results.append({"env_id": ENV, "policy": "hold", "episode": 0, "seed": 0,
                        "cumulative_reward": 1.0, "success": 0, "steps": 5,
                        "env_kwargs": kwargs, "error": ""})
    assert sorted(a.method for a in leaderboard.load([tmp_path / "kw.csv"])) == [
        "hold {defaults}", "hold {obs_mode=state}"]
