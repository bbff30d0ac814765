"""Nothing lost, nobody in: each failure an attack on 0.1.0 found, as a test, numbered as in
docs/architecture.md, "Robustness"."""

from __future__ import annotations

import copy
import os
import pickle
import resource
import signal
import socket
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import gymnasium as gym
import msgpack
import numpy as np
import pytest
from servers import serve_in_subprocess, stop
from test_run_cli import cli, cli_env, command, default_sigint, wait_for_rows
from websockets.exceptions import ConnectionClosed, InvalidHandshake
from websockets.sync.client import connect

from reactvla_bench.evaluate import RunConfig, evaluate
from reactvla_bench.results import COLUMNS, ResultsFile, read_rows
from reactvla_bench.serving.wire import PROTOCOL_VERSION, decode, encode, space_to_wire

HERE = Path(__file__).parent
ENV = "RoboIMI-Transfer-v0"
BASE = ["run", "--policy", "scripted", "--env", ENV]
MIB = 1024 * 1024


def peak_rss_mb(pid: int) -> float:
    """The process's resident-memory high-water mark (Linux: VmHWM)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmHWM")


def hello(connection, **fields):
    connection.send(encode({"type": "hello", "protocol": PROTOCOL_VERSION, **fields}))
    return decode(connection.recv(timeout=30))


def send_and_expect_close_or_error(url: str, frame: bytes) -> str:
    """Send ``frame`` as the first frame; what came back: an error reply or a close."""
    try:
        with connect(url, compression=None, open_timeout=30) as connection:
            connection.send(frame)
            reply = decode(connection.recv(timeout=30))
            return f"error: {reply['message']}" if reply["type"] == "error" else "answered"
    except (ConnectionClosed, OSError) as error:
        return f"closed: {error}"


# ------------------------------------------------------------------ 1. memory before hello

def test_1_unauthenticated_frames_cannot_blow_up_the_servers_memory():
    process, url = serve_in_subprocess("--policy", "hold", "--token", "s3cret",
                                       "--max-frame-mb", "32")
    try:
        before = peak_rss_mb(process.pid)
        empty_maps = lambda size: msgpack.packb([{}] * size)  # noqa: E731 - 1 byte a map
        outcomes = [send_and_expect_close_or_error(url, empty_maps(8 * MIB)),
                    send_and_expect_close_or_error(url, empty_maps(32 * MIB))]
        threads = [threading.Thread(target=lambda: outcomes.append(
            send_and_expect_close_or_error(url, b"\x80" * (100 * MIB)))) for _ in range(6)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=120)
        assert all(outcome.startswith("closed") for outcome in outcomes), outcomes
        # After the hello, a frame of empty maps within the limit is refused, not built.
        with connect(url, compression=None, max_size=64 * MIB) as connection:
            assert hello(connection, token="s3cret")["type"] == "hello"
            connection.send(msgpack.packb({"type": "infer", "obs": [[{}] * 9000] * 1000}))
            reply = decode(connection.recv(timeout=60))
            assert reply["type"] == "error" and "at most" in reply["message"]
        assert process.poll() is None
        growth = peak_rss_mb(process.pid) - before
        assert growth < 150, f"the server's memory grew by {growth:.0f} MB"
    finally:
        stop(process)


# ------------------------------------------------------------ 2. out of file descriptors

def test_2_running_out_of_file_descriptors_is_logged_and_survived(tmp_path):
    log = tmp_path / "server.log"
    path = os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")])
    with open(log, "w") as stderr:
        process = subprocess.Popen(
            [sys.executable, "-m", "reactvla_bench.cli", "serve", "--policy", "hold",
             "--port", "0"], stdout=subprocess.PIPE, stderr=stderr, text=True,
            env={**os.environ, "PYTHONPATH": path})
    try:
        line = process.stdout.readline()
        assert line.startswith("serving "), log.read_text()
        port = int(line.split(" on ")[1].split()[0].rsplit(":", 1)[1])
        # Room for four more descriptors than the serving process holds now.
        held = len(os.listdir(f"/proc/{process.pid}/fd"))
        resource.prlimit(process.pid, resource.RLIMIT_NOFILE, (held + 4, held + 4))
        sockets = []
        for _ in range(40):  # silent clients: each holds one of the server's descriptors
            sockets.append(socket.create_connection(("127.0.0.1", port), timeout=10))
        deadline = time.monotonic() + 30
        while "accept failed" not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert "accept failed" in log.read_text(), log.read_text()
        assert process.poll() is None, "the server exited"
        for sock in sockets:
            sock.close()
        deadline = time.monotonic() + 60
        while True:  # the descriptors come back, and a client is served again
            try:
                with connect(f"ws://127.0.0.1:{port}", open_timeout=5) as connection:
                    assert hello(connection)["type"] == "hello"
                break
            except (OSError, TimeoutError, ConnectionClosed, InvalidHandshake):
                assert time.monotonic() < deadline, log.read_text()
                time.sleep(0.5)
    finally:
        process.kill()
        process.wait(timeout=30)
        process.stdout.close()


# ---------------------------------------------------- 3. malformed resets and odd tokens

def test_3_malformed_resets_and_non_ascii_tokens_get_error_frames():
    from test_serving import served

    from reactvla_bench.registry import make_policy

    with served(lambda: make_policy("hold"), "hold", token="sécret-☃") as server:
        with connect(server.url) as connection:
            assert hello(connection, token="sécret-☃")["type"] == "hello"  # non-ASCII ok
            for space in ([1, 2], "box", {"kind": "box"}, {"kind": "box", "low": "x",
                                                           "high": [1], "dtype": "<f4"}):
                task = {"env_id": ENV, "observation_space": space, "action_space": space}
                connection.send(encode({"type": "reset", "task": task}))
                reply = decode(connection.recv(timeout=10))
                assert reply["type"] == "error" and "malformed task" in reply["message"]
        with connect(server.url) as connection:
            reply = hello(connection, token="naïve")
            assert reply["type"] == "error" and "token" in reply["message"]
        with connect(server.url) as connection:
            reply = hello(connection, token=["not", "text"])
            assert reply["type"] == "error" and "token" in reply["message"]


# --------------------------------------------------------- 4. the server sizes its reply

def test_4_the_client_cannot_size_the_servers_reply():
    process, url = serve_in_subprocess("--policy", "hold", "--max-frame-mb", "8")
    try:
        before = peak_rss_mb(process.pid)
        state = gym.spaces.Box(-1, 1, (16,), np.float32)
        with connect(url, compression=None, max_size=64 * MIB) as connection:
            assert hello(connection)["type"] == "hello"
            for action in ({"kind": "multi_binary", "n": [100000, 100000]},
                           {"kind": "multi_binary", "n": [4000, 4000]}):
                task = {"env_id": ENV, "observation_space": {"kind": "dict", "spaces": {
                    "state": space_to_wire(state)}}, "action_space": action}
                connection.send(encode({"type": "reset", "task": task}))
                reply = decode(connection.recv(timeout=60))
                if reply["type"] == "ok":  # within the space limit: the reply is bounded
                    connection.send(encode({"type": "infer",
                                            "obs": {"state": np.zeros(16, np.float32)}}))
                    reply = decode(connection.recv(timeout=60))
                assert reply["type"] == "error", reply
                assert "over" in reply["message"] and "limit" in reply["message"]
        assert process.poll() is None
        assert peak_rss_mb(process.pid) - before < 200
    finally:
        stop(process)


# ------------------------------------------------------------ 5. checkpoints that run code

class _Plant:
    """Unpickling this creates a file: proof that loading ran code."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (Path.touch, (Path(self.path),))


def test_5_an_sb3_model_with_a_code_running_pickle_is_refused(tmp_path):
    pytest.importorskip("stable_baselines3")
    import base64
    import json

    import cloudpickle

    model = tmp_path / "agent"
    result = cli("train", "--policy", "sb3", "--env", "FetchReach-v4", "--steps", "64",
                 "--out", str(model), "--policy-kwargs", "algo=PPO", "n_steps=32",
                 "batch_size=32")
    if result.returncode != 0 and "gymnasium_robotics" in result.stderr:
        pytest.skip("needs gymnasium-robotics")
    assert result.returncode == 0, result.stderr
    zipped, marker = model / "agent.zip", tmp_path / "code-ran"
    with zipfile.ZipFile(zipped) as archive:
        files = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(files["data"])
    data["evil"] = {":type:": "<class 'object'>", ":serialized:": base64.b64encode(
        cloudpickle.dumps(_Plant(marker))).decode()}
    files["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(zipped, "w") as archive:
        for name, content in files.items():
            archive.writestr(name, content)
    out = tmp_path / "r.csv"
    refused = cli("run", "--policy", "sb3", "--checkpoint", str(model), "--env",
                  "FetchReach-v4", "--episodes", "1", "--out", str(out))
    assert refused.returncode == 2 and "--trust-checkpoint" in refused.stderr
    assert "evil" in refused.stderr and not marker.exists()
    trusted = cli("run", "--policy", "sb3", "--checkpoint", str(model), "--env",
                  "FetchReach-v4", "--episodes", "1", "--trust-checkpoint", "--out", str(out))
    assert trusted.returncode == 0, trusted.stderr
    assert marker.exists()  # the user said it may run code, and it did
    assert json.loads(read_rows(out)[0]["policy_kwargs"]) == {"trust_checkpoint": True}


def test_5_a_lerobot_processor_naming_a_foreign_class_is_refused(tmp_path):
    from reactvla_bench.registry import make_policy

    (tmp_path / "config.json").write_text('{"type": "act"}')
    (tmp_path / "policy_preprocessor.json").write_text(
        '{"name": "p", "steps": [{"class": "subprocess.Popen", "config": {"args": '
        '["touch", "x"]}}, {"registry_name": "normalizer_processor"}]}')
    with pytest.raises(ValueError, match="subprocess.Popen.*--trust-checkpoint"):
        make_policy("lerobot", checkpoint=str(tmp_path))


# -------------------------------------------------------- 6. every planned episode a row

@pytest.mark.parametrize("workers", ["1", "2"])
def test_6_an_env_that_fails_to_reset_gives_an_error_row_and_exit_3(tmp_path, workers):
    out = tmp_path / "r.csv"
    result = cli("run", "--policy", "random", "--env", "odd_envs:Flaky-v0",
                 "--episodes", "8", "--workers", workers, "--out", str(out))
    assert result.returncode == 3, result.stderr
    assert "Traceback" not in result.stderr
    assert "1 of 8 episodes ended in an error" in result.stderr
    assert "env.reset raised RuntimeError: the simulator would not start" in result.stderr
    rows = read_rows(out)
    assert sorted(int(row["seed"]) for row in rows) == list(range(8))
    assert [row["seed"] for row in rows if row["error"]] == ["3"]


def test_6_a_negative_seed_is_refused_up_front(tmp_path):
    result = cli(*BASE, "--seed", "-3", "--workers", "2", "--out", str(tmp_path / "r.csv"))
    assert result.returncode == 2 and "--seed must be a whole number >= 0" in result.stderr
    assert not (tmp_path / "r.csv").exists()


def test_6_workers_that_die_give_crash_rows_and_successors(tmp_path):
    out = tmp_path / "r.csv"
    result = cli(*BASE[:2], "harness_policies:DyingPolicy", *BASE[3:], "--episodes", "3",
                 "--workers", "2", "--max-steps", "40", "--policy-kwargs", "die_at=5",
                 "--out", str(out))
    # Each worker dies in its first episode: a crash row each, and a successor plays on.
    assert result.returncode == 3, result.stderr
    rows = read_rows(out)
    assert sorted(row["seed"] for row in rows) == ["0", "1", "2"]
    assert all("worker process died (exit code -9)" in row["error"] for row in rows)
    assert "3 of 3 episodes ended in an error" in result.stderr


# ------------------------------------------------------- 7. workers die with their parent

def children_of(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                found.append(int(entry.name))
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGTERM])
def test_7_workers_end_with_their_parent(tmp_path, how):
    out = tmp_path / "r.csv"
    process = subprocess.Popen(command(*BASE, "--episodes", "5000", "--max-steps", "200",
                                       "--workers", "2", "--out", str(out)),
                               env=cli_env(), stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)
    wait_for_rows(out, 2, process)
    workers = [pid for pid in children_of(process.pid) if alive(pid)]
    assert workers, "the run has worker processes"
    process.send_signal(how)
    _, stderr = process.communicate(timeout=60)
    if how == signal.SIGTERM:
        assert process.returncode == 130 and "Traceback" not in stderr
    deadline = time.monotonic() + 15
    while any(alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(alive(pid) for pid in workers), "orphaned workers keep running"
    assert out.read_text().endswith("\n")


# ------------------------------------------------ 8. concurrent runs of the same episodes

def test_8_two_runs_of_the_same_episodes_count_once(tmp_path):
    out = tmp_path / "r.csv"
    args = command(*BASE, "--episodes", "20", "--max-steps", "60", "--out", str(out))
    runs = [subprocess.Popen(args, env=cli_env(), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outputs = [run.communicate(timeout=600) for run in runs]
    assert [run.returncode for run in runs] == [0, 0], outputs
    assert len(read_rows(out)) >= 20  # duplicates may be written, never counted
    summary = cli(*BASE, "--episodes", "20", "--max-steps", "60", "--out", str(out))
    assert " 20 " in summary.stdout.splitlines()[1] and "0 episodes played" in summary.stdout
    board = cli("leaderboard", str(out), "--table", "runs")
    assert "| scripted\u2020 | RoboIMI-Transfer-v0 | 20 |" in board.stdout, board.stdout


# --------------------------------------------------------------------- 9. a full disk

def limited_append(path: Path, size_limit: int, row: dict) -> subprocess.CompletedProcess:
    """Append ``row`` to ``path`` in a process that may not grow any file past
    ``size_limit`` bytes (a disk that fills up there)."""
    code = ("import resource, signal, sys, json;"
            "signal.signal(signal.SIGXFSZ, signal.SIG_IGN);"
            f"resource.setrlimit(resource.RLIMIT_FSIZE, ({size_limit}, {size_limit}));"
            "from reactvla_bench.results import ResultsFile;"
            f"ResultsFile({str(path)!r}).append(json.loads(sys.argv[1]))")
    import json

    return subprocess.run([sys.executable, "-c", code, json.dumps(row)], capture_output=True,
                          text=True, timeout=120)


def a_row(seed: int, error: str = "") -> dict:
    return {"env_id": ENV, "policy": "hold", "episode": seed, "seed": seed,
            "cumulative_reward": 1.5, "success": 0, "steps": 10, "error": error}


def test_9_a_full_disk_loses_no_row(tmp_path):
    path = tmp_path / "r.csv"
    results = ResultsFile(path)
    results.append(a_row(0))
    results.append(a_row(1, error="policy.infer raised ValueError: line one\nline two"))
    before = path.read_bytes()
    # The disk fills in the middle of the next row: it is cut back, and the error says so.
    result = limited_append(path, len(before) + 40, a_row(2, error="x\ny\nz" * 20))
    assert result.returncode != 0 and "cannot write" in result.stderr
    assert "File too large" in result.stderr or "No space" in result.stderr
    assert path.read_bytes() == before
    assert [row["seed"] for row in read_rows(path)] == ["0", "1"]


def test_9_a_row_cut_inside_a_multiline_field_is_dropped_whole(tmp_path):
    path = tmp_path / "r.csv"
    results = ResultsFile(path)
    results.append(a_row(0, error="first\nsecond"))
    complete = path.read_bytes()
    ResultsFile(path).append(a_row(1, error="alpha\nbeta\ngamma"))
    whole = path.read_bytes()
    cut = whole[: whole.index(b"beta") + 2]  # killed inside the quoted, multi-line error
    path.write_bytes(cut)
    assert [row["seed"] for row in read_rows(path)] == ["0"]
    resumed = ResultsFile(path)
    resumed.append(a_row(2))
    rows = read_rows(path)
    assert [row["seed"] for row in rows] == ["0", "2"]
    assert rows[0]["error"] == "first\nsecond"
    assert path.read_bytes().startswith(complete)


def test_9_upgrading_an_old_file_on_a_full_disk_changes_nothing(tmp_path):
    old_columns = [c for c in COLUMNS if c not in ("task_id", "init_state_id", "protocol",
                                                   "server_ms_mean", "transport_ms_mean")]
    path = tmp_path / "old.csv"
    lines = [",".join(old_columns)]
    for seed in range(30):
        values = {c: "" for c in old_columns}
        values.update(env_id=ENV, policy="hold", episode=str(seed), seed=str(seed),
                      cumulative_reward="1.5", success="0", steps="10")
        lines.append(",".join(values[c] for c in old_columns))
    path.write_text("\n".join(lines) + "\n")
    before = path.read_bytes()
    result = limited_append(path, len(before) + 50, a_row(99))  # the upgrade does not fit
    assert result.returncode != 0 and "cannot upgrade" in result.stderr
    assert "the file is unchanged" in result.stderr
    assert path.read_bytes() == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".old.csv")]
    ResultsFile(path).append(a_row(99))  # with room, the upgrade keeps every row
    assert [row["seed"] for row in read_rows(path)] == [str(s) for s in range(30)] + ["99"]


# ------------------------------------------------------------------- 10. damaged files

def one_line_error(result, *needles):
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert len(lines[0]) < 400, lines[0]
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_10_damaged_files_are_one_line_errors(tmp_path):
    good = tmp_path / "good.csv"
    assert cli(*BASE, "--episodes", "2", "--max-steps", "30", "--out", str(good)).returncode == 0
    text = good.read_text()

    partial = tmp_path / "partial.csv"  # a writer killed inside the header: no row lost
    partial.write_text(text.split("\n")[0][:37])
    assert cli(*BASE, "--episodes", "1", "--max-steps", "30",
               "--out", str(partial)).returncode == 0
    assert [row["seed"] for row in read_rows(partial)] == ["0"]

    garbage = tmp_path / "garbage.csv"
    header, first, second = text.splitlines()[:3]
    values = first.split(",")
    values[COLUMNS.index("cumulative_reward")] = "lots"
    garbage.write_text("\n".join([header, ",".join(values), second]) + "\n")
    one_line_error(cli("leaderboard", str(garbage)), "line 2", "cumulative_reward", "'lots'")
    one_line_error(cli(*BASE, "--episodes", "2", "--out", str(garbage)), "cumulative_reward")

    binary = tmp_path / "binary.csv"
    binary.write_bytes(text.encode() + b"\xff\xfe" * 50_000 + b"\n")
    one_line_error(cli("leaderboard", str(binary)), "not UTF-8")

    folder = tmp_path / "folder.csv"
    folder.mkdir()
    one_line_error(cli(*BASE, "--episodes", "1", "--out", str(folder)), "is a folder")
    one_line_error(cli(*BASE, "--episodes", "1", "--out", "/dev/full"), "not a regular file")
    one_line_error(cli(*BASE, "--episodes", "1", "--out", "/proc/version/r.csv"),
                   "cannot write")


def test_10_a_finished_file_needs_no_write_access(tmp_path, monkeypatch):
    out = tmp_path / "r.csv"
    config = RunConfig(policy="scripted", env_id=ENV, out=str(out), episodes=2, max_steps=30)
    evaluate(config)

    def no_writes(*args, **kwargs):
        raise PermissionError(13, "Read-only file system")

    monkeypatch.setattr(ResultsFile, "_open_locked", no_writes)
    report = evaluate(config)
    assert report.played == 0 and len(report.rows) == 2


# --------------------------------------------------------------- 11. a run that never ends

def test_11_a_step_limit_that_cannot_end_an_episode_is_refused(tmp_path):
    for value in ("-1", "0", "2.5"):
        one_line_error(cli(*BASE, "--episodes", "1", "--out", str(tmp_path / "r.csv"),
                           "--env-kwargs", f"max_episode_steps={value}"),
                       "--env-kwargs max_episode_steps must be a whole number >= 1")


def test_11_an_env_without_a_step_limit_is_stopped_with_an_error():
    from odd_envs import EndlessEnv

    from reactvla_bench.harness import Timing, run_episode
    from reactvla_bench.policies.simple import RandomPolicy

    outcome = run_episode(EndlessEnv(), RandomPolicy(), "endless", 0, Timing(), step_cap=500)
    assert outcome.steps == 500 and "did not end the episode within 500 steps" in outcome.error


# -------------------------------------------------------------------- 12. env copies

def test_12_a_copied_roboimi_env_keeps_its_state_and_a_new_one_needs_reset():
    env = gym.make(ENV, obs_mode="state").unwrapped
    try:
        env.reset(seed=3)
        target = env.hold_action() + 0.05
        for _ in range(40):
            env.step(target)
        copies = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
        expected = env.step(target)
        for other in copies:
            assert other.data.time == pytest.approx(env.data.time - 1.0 / env.control_hz)
            got = other.step(target)
            np.testing.assert_array_equal(got[0]["state"], expected[0]["state"])
            np.testing.assert_array_equal(got[0]["env_state"], expected[0]["env_state"])
            assert got[1] == expected[1]
            other.close()
    finally:
        env.close()
    fresh = gym.make(ENV, obs_mode="state").unwrapped
    with pytest.raises(gym.error.ResetNeeded):
        fresh.step(fresh.action_space.sample())
    fresh.close()


# ----------------------------------------------------------- 13. rows of another version

def test_13_rows_of_another_version_are_said_and_can_be_replayed(tmp_path):
    out = tmp_path / "r.csv"
    args = [*BASE, "--episodes", "3", "--max-steps", "30", "--out", str(out)]
    assert cli(*args).returncode == 0
    lines = out.read_text().splitlines()
    column = COLUMNS.index("mujoco_version")
    edited = [lines[0]]
    for line in lines[1:]:
        values = line.split(",")
        values[column] = "3.3.2"
        edited.append(",".join(values))
    out.write_text("\n".join(edited) + "\n")
    again = cli(*args)
    assert again.returncode == 0 and "0 episodes played" in again.stdout
    assert "3 of the 3 planned episodes" in again.stderr
    assert "mujoco_version 3.3.2" in again.stderr and "--replay-stale" in again.stderr
    replayed = cli(*args, "--replay-stale")
    assert replayed.returncode == 0 and "3 episodes played" in replayed.stdout
    rows = read_rows(out)
    assert len(rows) == 6  # append-only: the old rows stay, the new ones supersede them
    from reactvla_bench.results import latest_rows

    assert {row["mujoco_version"] for row in latest_rows(rows)} != {"3.3.2"}


def test_error_rows_can_be_retried_without_losing_clean_ones(tmp_path):
    out = tmp_path / "r.csv"
    args = ["run", "--env", ENV, "--episodes", "4", "--max-steps", "30", "--out", str(out)]
    first = cli(*args, "--policy", "harness_policies:RaisingPolicy")
    assert first.returncode == 3 and "2 of 4 episodes ended in an error" in first.stderr
    clean = {row["seed"]: row for row in read_rows(out) if not row["error"]}
    retried = cli(*args, "--policy", "harness_policies:RaisingPolicy", "--retry-errors")
    assert "retrying 2 episodes" in retried.stderr
    rows = read_rows(out)
    assert len(rows) == 6 and {row["seed"]: row for row in rows[:4] if not row["error"]} == clean
