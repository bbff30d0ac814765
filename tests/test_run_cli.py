"""``reactvla-bench run`` as a user runs it: in a subprocess, killed, interrupted, misused."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from reactvla_bench.results import COLUMNS, TIMING_COLUMNS, read_rows

HERE = Path(__file__).parent
BASE = ["run", "--policy", "scripted", "--env", "RoboIMI-Transfer-v0"]


def cli_env(extra_path: str | None = None) -> dict[str, str]:
    paths = [str(HERE)] + ([extra_path] if extra_path else [])
    old = os.environ.get("PYTHONPATH")
    return {**os.environ, "PYTHONPATH": os.pathsep.join(paths + ([old] if old else []))}


def command(*args: str) -> list[str]:
    return [sys.executable, "-m", "reactvla_bench.cli", *args]


def cli(*args: str, timeout: float = 300, extra_path: str | None = None):
    return subprocess.run(command(*args), capture_output=True, text=True, timeout=timeout,
                          env=cli_env(extra_path))


def default_sigint() -> None:
    """In the child: Ctrl-C's default action, even where the tests run in a background job
    of a shell without job control, whose children start with SIGINT ignored."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def wait_for_rows(path: Path, count: int, process: subprocess.Popen, timeout: float = 120):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and len(read_rows(path)) >= count:
            return
        assert process.poll() is None, "the run ended before it could be interrupted"
        time.sleep(0.05)
    raise AssertionError(f"fewer than {count} rows after {timeout} s")


def test_run_prints_the_summary_and_writes_the_columns(tmp_path):
    out = tmp_path / "r.csv"
    result = cli(*BASE, "--episodes", "4", "--workers", "2", "--max-steps", "150",
                 "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "reward mean±std" in result.stdout and "success [95% CI]" in result.stdout
    assert "latency p50/p95/p99 ms" in result.stdout
    assert "RoboIMI-Transfer-v0  scripted" in result.stdout
    rows = read_rows(out)
    assert len(rows) == 4 and list(rows[0]) == COLUMNS


def test_sigkill_then_resume_gives_the_uninterrupted_rows(tmp_path):
    args = [*BASE, "--episodes", "8", "--max-steps", "200"]
    killed = tmp_path / "killed.csv"
    process = subprocess.Popen(command(*args, "--out", str(killed)), env=cli_env(),
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_for_rows(killed, 3, process)
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=30)
    assert 3 <= len(read_rows(killed)) < 8
    resumed = cli(*args, "--out", str(killed))
    assert resumed.returncode == 0, resumed.stderr
    assert "already in the file" in resumed.stdout
    reference = tmp_path / "reference.csv"
    assert cli(*args, "--out", str(reference)).returncode == 0

    def by_seed(path):
        rows = read_rows(path)
        seeds = [row["seed"] for row in rows]
        assert len(seeds) == len(set(seeds)) == 8, "duplicate or missing episodes"
        ignore = TIMING_COLUMNS | {"host", "git_commit"}
        return {row["seed"]: {k: v for k, v in row.items() if k not in ignore}
                for row in rows}

    assert by_seed(killed) == by_seed(reference)


def test_ctrl_c_saves_every_finished_episode(tmp_path):
    # Far more episodes than can finish before the interrupt (an episode takes ~50 ms), so
    # a busy machine cannot let the run end on its own first.
    out = tmp_path / "r.csv"
    process = subprocess.Popen(command(*BASE, "--episodes", "5000", "--max-steps", "200",
                                       "--out", str(out)),
                               env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, preexec_fn=default_sigint)
    wait_for_rows(out, 2, process)
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == 130
    assert "Traceback" not in stderr
    assert "interrupted" in stderr
    saved = len(read_rows(out))
    assert saved >= 2
    assert out.read_text().endswith("\n")


def test_ctrl_c_with_workers(tmp_path):
    out = tmp_path / "r.csv"
    process = subprocess.Popen(command(*BASE, "--episodes", "5000", "--max-steps", "200",
                                       "--workers", "2", "--out", str(out)),
                               env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, preexec_fn=default_sigint)
    wait_for_rows(out, 2, process)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130 and "Traceback" not in stderr


def one_line_error(result, *needles: str) -> None:
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for needle in needles:
        assert needle in lines[0]


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    out = str(tmp_path / "r.csv")
    one_line_error(cli("run", "--policy", "scripted", "--env", "RoboIMI-Transfr-v0",
                       "--out", out), "RoboIMI-Transfer-v0")
    one_line_error(cli("run", "--policy", "scriptd", "--env", "RoboIMI-Transfer-v0",
                       "--out", out), "'scripted'")
    one_line_error(cli("run", "--policy", "replay", "--env", "RoboIMI-Transfer-v0",
                       "--checkpoint", str(tmp_path / "nope.hdf5"), "--out", out),
                   "does not exist")
    one_line_error(cli(*BASE, "--out", out, "--env-kwargs", "max_episode_steps"),
                   "key=value")
    one_line_error(cli(*BASE, "--out", out, "--policy-kwargs", "chunk=0"), "chunk")
    one_line_error(cli(*BASE, "--out", out, "--env-kwargs", "obs_mode=rgb"),
                   "obs_mode")
    one_line_error(cli(*BASE, "--out", out, "--episodes", "0"), "--episodes")
    one_line_error(cli(*BASE, "--out", out, "--latency-ms", "10"), "simulated")
    one_line_error(cli("run", "--policy", "no_such_module:Thing", "--env",
                       "RoboIMI-Transfer-v0", "--out", out), "no_such_module")


def test_third_party_policy_through_an_entry_point(tmp_path):
    """A package outside this repo adds --policy mine with one entry-point line."""
    dist = tmp_path / "site" / "mine_policy-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mine-policy\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[reactvla_bench.policies]\nmine = harness_policies:SleepyScripted\n")
    site = str(tmp_path / "site")
    listed = cli("list", extra_path=site)
    assert listed.returncode == 0 and "  mine" in listed.stdout
    out = tmp_path / "r.csv"
    result = cli("run", "--policy", "mine", "--env", "RoboIMI-Transfer-v0", "--episodes", "1",
                 "--max-steps", "250", "--out", str(out), extra_path=site)
    assert result.returncode == 0, result.stderr
    assert read_rows(out)[0]["success"] == "1"
