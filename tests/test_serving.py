"""The policy server and its client: wire format, parity with in-process runs, faults."""

from __future__ import annotations

import subprocess
import sys
import threading
from contextlib import contextmanager
from pathlib import Path

import gymnasium as gym
import msgpack
import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from reactvla_bench.evaluate import RunConfig, SetupError, evaluate
from reactvla_bench.policies.base import TaskSpec
from reactvla_bench.registry import make_policy, register_policy
from reactvla_bench.serving.server import PolicyServer
from reactvla_bench.serving.wire import (
    PROTOCOL_VERSION,
    WireError,
    decode,
    encode,
    space_from_wire,
    space_to_wire,
)

sys.path.insert(0, str(Path(__file__).parent))
from harness_policies import LookingPolicy, RaisingPolicy  # noqa: E402
from servers import serve_in_subprocess, stop  # noqa: E402

ENV = "RoboIMI-Transfer-v0"


@contextmanager
def served(factory, name="test", **kwargs):
    server = PolicyServer(factory, name, port=0, log=lambda line: None, **kwargs)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.shutdown()
        thread.join(timeout=10)


def hello(connection, **fields):
    connection.send(encode({"type": "hello", "protocol": PROTOCOL_VERSION, **fields}))
    return decode(connection.recv(timeout=10))


# ------------------------------------------------------------------------- the wire format

def test_arrays_and_maps_round_trip_exactly():
    rng = np.random.default_rng(0)
    message = {"type": "infer", "obs": {
        "images": {"top": rng.integers(0, 256, (96, 96, 3), dtype=np.uint8)},
        "state": rng.normal(size=16).astype(np.float32),
        "env_state": rng.normal(size=(3, 2)),  # float64, 2-D
        "flags": np.array([True, False]), "empty": np.zeros((0, 4), np.int16),
        "scalar": np.float32(1.5), "text": "pick up the peg",
    }}
    back = decode(encode(message))
    for key in ("state", "env_state", "flags", "empty"):
        assert back["obs"][key].dtype == message["obs"][key].dtype
        np.testing.assert_array_equal(back["obs"][key], message["obs"][key])
    np.testing.assert_array_equal(back["obs"]["images"]["top"], message["obs"]["images"]["top"])
    assert back["obs"]["scalar"] == 1.5 and back["obs"]["text"] == "pick up the peg"
    back["obs"]["state"][0] = 0.0  # decoded arrays are writable


def test_bad_frames_and_values_are_wire_errors():
    with pytest.raises(WireError, match="dtype object"):
        encode({"type": "x", "a": np.array([object()])})
    with pytest.raises(WireError, match="cannot send a value of type"):
        encode({"type": "x", "a": object()})
    with pytest.raises(WireError, match="not a msgpack frame"):
        decode(b"\xc1\xc1\xc1")
    with pytest.raises(WireError, match="string 'type'"):
        decode(msgpack.packb([1, 2]))
    with pytest.raises(WireError, match="text frame"):
        decode("hello")
    header = msgpack.packb(["<f4", [4]])
    short = msgpack.packb({"type": "x", "a": msgpack.ExtType(1, header + b"\0" * 8)})
    with pytest.raises(WireError, match="needs 16 bytes"):
        decode(short)


def test_spaces_round_trip(make_env):
    env = make_env(ENV, obs_mode="all")
    for space in (env.observation_space, env.action_space,
                  gym.spaces.Discrete(3, start=1), gym.spaces.MultiDiscrete([2, 5]),
                  gym.spaces.Tuple([gym.spaces.MultiBinary(4), gym.spaces.Text(20)])):
        assert space_from_wire(decode(encode({"type": "s", "s": space_to_wire(space)}))["s"]) \
            == space


# ------------------------------------------------------------------ served against in-process

def run(tmp_path, policy, name, **kwargs):
    config = RunConfig(policy=policy, env_id=ENV, out=str(tmp_path / f"{name}.csv"),
                       episodes=2, seed=3, max_steps=60, **kwargs)
    return evaluate(config).rows


@pytest.mark.parametrize("policy", ["scripted", "looking"])
def test_a_served_policy_gives_the_in_process_rewards(tmp_path, policy):
    """Same seeds, same rewards and steps; the served run also has its server and transport
    columns. "looking" carries images and an observation history over the wire."""
    register_policy("looking", LookingPolicy)
    local = run(tmp_path, policy, "local")
    with served(lambda: make_policy(policy), policy) as server:
        remote = run(tmp_path, "remote", "remote", policy_kwargs={"url": server.url})
    assert [row["seed"] for row in remote] == [row["seed"] for row in local] == ["3", "4"]
    for mine, theirs in zip(remote, local, strict=True):
        assert mine["error"] == theirs["error"] == ""
        assert mine["cumulative_reward"] == theirs["cumulative_reward"]
        assert mine["steps"] == theirs["steps"] == "60"
        assert float(mine["server_ms_mean"]) > 0 and float(mine["transport_ms_mean"]) > 0
        assert float(mine["latency_ms_mean"]) >= float(mine["server_ms_mean"])
        assert theirs["server_ms_mean"] == theirs["transport_ms_mean"] == ""


def test_a_policy_fault_on_the_server_is_an_error_row_and_serving_goes_on(tmp_path):
    with served(RaisingPolicy, "raising") as server:
        rows = run(tmp_path, "remote", "raising", policy_kwargs={"url": server.url})
    assert "policy server: policy.infer raised RuntimeError: boom" in rows[0]["error"]  # seed 3
    assert rows[1]["error"] == "" and rows[1]["steps"] == "60"  # seed 4: even, no fault


def test_killing_the_server_mid_run_gives_error_rows_and_a_completed_run(tmp_path):
    # 60 hold calls an episode: the first completes, the second dies at call 90 (mid-way),
    # the third finds no server.
    process, url = serve_in_subprocess("--policy", "harness_policies:DyingPolicy",
                                       "--policy-kwargs", "die_at=90")
    try:
        config = RunConfig(policy="remote", env_id=ENV, out=str(tmp_path / "dying.csv"),
                           episodes=3, max_steps=60, policy_kwargs={"url": url})
        report = evaluate(config)
    finally:
        stop(process)
    rows = report.rows
    assert len(rows) == 3 and not report.interrupted
    assert rows[0]["error"] == "" and rows[0]["steps"] == "60"
    assert "closed the connection" in rows[1]["error"] and rows[1]["steps"] == "29"
    assert "cannot reach the policy server" in rows[2]["error"]


def test_oversized_and_malformed_frames_get_error_replies_and_serving_goes_on():
    with served(lambda: make_policy("hold"), "hold", max_frame_bytes=64 * 1024) as server:
        env = gym.make(ENV, obs_mode="state")
        obs, _ = env.reset(seed=0)
        task = {"env_id": ENV, "instruction": "", "control_hz": 50.0, "seed": 0,
                "observation_space": space_to_wire(env.observation_space),
                "action_space": space_to_wire(env.action_space)}
        # A frame over the limit is never read: websockets closes with 1009 (too big).
        with connect(server.url, compression=None) as connection:
            assert hello(connection)["policy"] == "hold"
            connection.send(b"\0" * 100_000)
            with pytest.raises(ConnectionClosed) as closed:
                connection.recv(timeout=10)
            assert closed.value.rcvd.code == 1009
        with connect(server.url, compression=None) as connection:
            assert hello(connection)["policy"] == "hold"
            for frame, problem in [(b"\xc1 not msgpack", "malformed frame"),
                                   ("a text frame", "text frame"),
                                   (encode({"type": "dance"}), "unknown frame type"),
                                   (encode({"type": "infer"}), "needs the field 'obs'"),
                                   (encode({"type": "reset", "task": {"env_id": 1}}),
                                    "malformed task")]:
                connection.send(frame)
                reply = decode(connection.recv(timeout=10))
                assert reply["type"] == "error" and problem in reply["message"], reply
            connection.send(encode({"type": "reset", "task": task}))
            assert decode(connection.recv(timeout=10))["type"] == "ok"
            connection.send(encode({"type": "infer", "obs": obs}))
            reply = decode(connection.recv(timeout=10))
            np.testing.assert_allclose(reply["action"][0], obs["state"], atol=1e-6)
            assert reply["compute_s"] >= 0
        with connect(server.url, compression=None) as connection:  # a new client is served
            assert hello(connection)["type"] == "hello"
        env.close()


def test_handshake_version_token_and_busy_server():
    with served(lambda: make_policy("hold"), "hold", token="s3cret") as server:
        with connect(server.url) as connection:
            reply = hello(connection, token="s3cret")
            assert reply["type"] == "hello" and reply["required_obs"] == ["state"]
            with connect(server.url) as second:  # one client at a time by default
                busy = hello(second, token="s3cret")
                assert busy["type"] == "error" and "server busy" in busy["message"]
        with connect(server.url) as connection:
            reply = hello(connection, token="wrong")
            assert reply["type"] == "error" and "token" in reply["message"]
        with connect(server.url) as connection:
            connection.send(encode({"type": "hello", "protocol": 99, "token": "s3cret"}))
            reply = decode(connection.recv(timeout=10))
            assert reply["type"] == "error" and "protocol version 99" in reply["message"]
        with pytest.raises(Exception, match="wrong or missing token"):
            make_policy("remote", url=server.url)
        assert make_policy("remote", url=server.url, token="s3cret").required_obs == ("state",)


def test_keep_alive_pings_are_answered_while_the_policy_computes():
    """A call far longer than the ping timeout: the connection survives (the I/O thread
    answers pings while the handler thread is inside infer; openpi #717 dropped them)."""
    from harness_policies import SleepyScripted

    with served(lambda: SleepyScripted(delay_ms=1500), "sleepy", ping_interval_s=0.1,
                ping_timeout_s=0.3) as server:
        policy = make_policy("remote", url=server.url)
        env = gym.make(ENV, obs_mode="state")
        obs, info = env.reset(seed=0)
        policy.reset(TaskSpec(ENV, "", env.observation_space, env.action_space, 50.0, seed=0))
        for _ in range(2):
            chunk = policy.infer(obs)
            assert chunk.shape == (1, 16) and policy.last_compute_s >= 1.5
        env.close()


def test_a_refused_connection_is_one_clear_line(tmp_path):
    import socket

    with socket.socket() as probe:  # a port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    config = RunConfig(policy="remote", env_id=ENV, out=str(tmp_path / "x.csv"), episodes=1,
                       policy_kwargs={"url": f"ws://127.0.0.1:{port}"})
    with pytest.raises(SetupError, match="cannot reach the policy server"):
        evaluate(config)
    result = subprocess.run(
        [sys.executable, "-m", "reactvla_bench.cli", "run", "--policy", "remote", "--env", ENV,
         "--episodes", "1", "--out", str(tmp_path / "y.csv"),
         "--policy-kwargs", f"url=ws://127.0.0.1:{port}"],
        capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "cannot reach the policy server" in result.stderr
    assert "Traceback" not in result.stderr
