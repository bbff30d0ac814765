"""A soak run of the policy server on loopback: legitimate clients play real episodes through
``--policy remote`` while a hostile client sends oversized, malformed and unauthenticated
frames; the legitimate rewards must equal the in-process ones and the server's memory must
stay flat.

    python benchmarks/serving_soak.py [--clients 4] [--calls 1000]

Every request loop is bounded (calls per client; the hostile client stops when they are
done) and only 127.0.0.1 is contacted.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

import gymnasium as gym
import msgpack
from stamp import stamp
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

import reactvla_bench  # noqa: F401 - registers the envs
from reactvla_bench.harness import Timing, run_episode
from reactvla_bench.registry import make_policy
from reactvla_bench.serving.launch import start_server, stop_server
from reactvla_bench.serving.wire import PROTOCOL_VERSION, decode, encode

ENV = "RoboIMI-Transfer-v0"
STEPS = 200  # per episode: one infer call per step (the scripted expert, chunk 1)
TOKEN = "soak"


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def episode_rewards(policy, seeds: list[int]) -> list[float]:
    env = gym.make(ENV, obs_mode="state", max_episode_steps=STEPS)
    try:
        return [run_episode(env, policy, ENV, seed, Timing()).cumulative_reward
                for seed in seeds]
    finally:
        env.close()


def hostile(url: str, stop: threading.Event, counts: dict[str, int]) -> None:
    """Oversized, malformed and unauthenticated frames, round after round, until told."""
    attacks = {
        "oversized hello": msgpack.packb([{}] * (8 * 1024 * 1024)),
        "not msgpack": b"\xc1\xc1\xc1 garbage",
        "bad token": encode({"type": "hello", "protocol": PROTOCOL_VERSION, "token": "x"}),
        "container bomb": None,  # after a hello: filled below
        "huge action space": None,
    }
    while not stop.is_set():
        for name, frame in attacks.items():
            try:
                with connect(url, compression=None, open_timeout=10,
                             max_size=64 * 1024 * 1024) as connection:
                    if frame is None:  # authenticated, then hostile
                        connection.send(encode({"type": "hello", "protocol": PROTOCOL_VERSION,
                                                "token": TOKEN}))
                        decode(connection.recv(timeout=10))
                        frame = (msgpack.packb({"type": "infer", "obs": [[{}] * 9000] * 500})
                                 if name == "container bomb" else encode({
                                     "type": "reset", "task": {
                                         "env_id": ENV, "observation_space": {"kind": "box",
                                                                              "low": [0.0],
                                                                              "high": [1.0],
                                                                              "dtype": "<f4"},
                                         "action_space": {"kind": "multi_binary",
                                                          "n": [100000, 100000]}}}))
                    connection.send(frame)
                    connection.recv(timeout=10)
            except (ConnectionClosed, OSError, TimeoutError):
                pass
            counts[name] = counts.get(name, 0) + 1
            if stop.is_set():
                return


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--calls", type=int, default=1000, help="infer calls per client")
    args = parser.parse_args()
    episodes = max(1, args.calls // STEPS)
    seeds = [[100 * client + i for i in range(episodes)] for client in range(args.clients)]

    expected = [episode_rewards(make_policy("scripted"), client_seeds) for client_seeds in seeds]
    process, url = start_server(["--policy", "scripted", "--token", TOKEN,
                                 "--max-clients", str(args.clients + 1)])
    samples: list[tuple[float, float]] = []
    stop, done = threading.Event(), threading.Event()
    counts: dict[str, int] = {}
    served: list[list[float] | None] = [None] * args.clients

    def watch() -> None:
        while not done.is_set():
            samples.append((time.monotonic(), rss_mb(process.pid)))
            time.sleep(0.25)

    def client(index: int) -> None:
        policy = make_policy("remote", url=url, token=TOKEN)
        try:
            served[index] = episode_rewards(policy, seeds[index])
        finally:
            policy.close()

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    attacker = threading.Thread(target=hostile, args=(url, stop, counts), daemon=True)
    started = time.monotonic()
    try:
        attacker.start()
        clients = [threading.Thread(target=client, args=(i,)) for i in range(args.clients)]
        for thread in clients:
            thread.start()
        for thread in clients:
            thread.join()
        stop.set()
        attacker.join(timeout=60)
        elapsed = time.monotonic() - started
        alive = process.poll() is None
    finally:
        done.set()
        watcher.join(timeout=5)
        stop_server(process)

    rss = [value for _, value in samples]
    equal = served == expected
    print(stamp("serving soak", f"{args.clients} clients", f"{args.calls} calls each"))
    print(f"{args.clients} clients x {episodes * STEPS} calls ({episodes} episodes of {STEPS} "
          f"steps each) plus one hostile client, {elapsed:.1f} s, server alive: {alive}")
    sent = ", ".join(f"{name} {count}" for name, count in counts.items())
    print(f"hostile frames sent: {sum(counts.values())} ({sent})")
    print(f"rewards equal to in-process: {equal} ({sum(len(s) for s in seeds)} episodes)")
    quarters = [rss[min(len(rss) - 1, len(rss) * q // 4)] for q in (1, 2, 3)]
    print(f"server RSS MB: start {rss[0]:.0f}, at a quarter, half, three quarters of the run "
          f"{', '.join(f'{q:.0f}' for q in quarters)}, peak {max(rss):.0f}, end {rss[-1]:.0f}; "
          f"from the quarter mark to the end {rss[-1] - quarters[0]:+.0f}")
    return 0 if equal and alive else 1


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(__file__))
    sys.exit(main())
