"""A fuzz test of the policy server's wire format (Hypothesis, bounded in examples and time):
every frame gets an answer or a clean close, the server keeps serving, and its memory stays
bounded."""

from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from servers import serve_in_subprocess, stop
from test_hardening import peak_rss_mb
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from reactvla_bench.serving.wire import PROTOCOL_VERSION, decode, encode

TOKEN = "fuzz"
# Close codes of a clean refusal: normal, protocol error, bad data, policy, too big, busy.
CLEAN_CLOSES = {1000, 1002, 1007, 1008, 1009, 1013}

scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1),
                    st.floats(allow_nan=True), st.text(max_size=20), st.binary(max_size=40))
values = st.recursive(scalars, lambda children: st.one_of(
    st.lists(children, max_size=6), st.dictionaries(st.text(max_size=8), children, max_size=6)),
    max_leaves=30)
kinds = st.sampled_from(["hello", "reset", "infer", "observe", "check", "bye", "dance"])
fields = st.dictionaries(st.sampled_from(["task", "obs", "spaces", "token", "protocol",
                                          "kind", "low", "high", "n"]), values, max_size=4)
messages = st.builds(lambda kind, rest: {"type": kind, **rest}, kinds, fields)
array_headers = st.builds(
    lambda dtype, shape, payload: msgpack.ExtType(1, msgpack.packb([dtype, shape]) + payload),
    st.one_of(st.sampled_from(["<f4", "|u1", "|O", "<U3", "|V0", "|S0", "<M8", "bogus"]),
              st.text(max_size=6)),
    st.lists(st.integers(-3, 2**40), max_size=5), st.binary(max_size=64))


def frames_of(message):
    return msgpack.packb(message, use_bin_type=True)


frames = st.one_of(
    st.binary(max_size=200),
    messages.map(frames_of),
    st.builds(lambda m, h: frames_of({**m, "obs": {"state": h}}), messages, array_headers),
    st.builds(lambda frame, cut: frame[:cut], messages.map(frames_of), st.integers(0, 50)),
    st.builds(lambda frame, at, byte: frame[:at] + bytes([byte]) + frame[at + 1:],
              messages.map(frames_of), st.integers(0, 40), st.integers(0, 255)),
)


@pytest.fixture(scope="module")
def server():
    process, url = serve_in_subprocess("--policy", "hold", "--token", TOKEN,
                                       "--max-frame-mb", "1")
    yield process, url
    stop(process)


def exchange(url: str, greet: bool, frame: bytes) -> str:
    """Send ``frame`` (after a hello if ``greet``): "answer", or "close CODE"."""
    try:
        with connect(url, compression=None, open_timeout=20) as connection:
            if greet:
                connection.send(encode({"type": "hello", "protocol": PROTOCOL_VERSION,
                                        "token": TOKEN}))
                assert decode(connection.recv(timeout=20))["type"] == "hello"
            connection.send(frame)
            reply = decode(connection.recv(timeout=20))
            assert isinstance(reply.get("type"), str)
            return "answer"
    except ConnectionClosed as closed:
        code = closed.rcvd.code if closed.rcvd else None
        return f"close {code}"


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(greet=st.booleans(), frame=frames)
def test_every_frame_gets_an_answer_or_a_clean_close(server, greet, frame):
    process, url = server
    outcome = exchange(url, greet, frame)
    if outcome.startswith("close"):
        code = int(outcome.split()[1]) if outcome.split()[1] != "None" else None
        assert code in CLEAN_CLOSES, outcome
    assert process.poll() is None, "the server died"


def test_after_the_fuzzing_the_server_serves_and_its_memory_is_bounded(server):
    process, url = server
    started = time.monotonic()
    with connect(url, compression=None) as connection:
        connection.send(encode({"type": "hello", "protocol": PROTOCOL_VERSION,
                                "token": TOKEN}))
        assert decode(connection.recv(timeout=20))["type"] == "hello"
        state = np.zeros(16, np.float32)
        connection.send(encode({"type": "infer", "obs": {"state": state}}))
        reply = decode(connection.recv(timeout=20))
        assert reply["type"] in ("action", "error")  # an error: no reset was sent
    assert time.monotonic() - started < 20
    assert peak_rss_mb(process.pid) < 400, "the server's memory grew under fuzzing"
