"""Batched serving: throughput and per-call latency against the number of clients, with and
without batching, and the rewards of a batched run against an unbatched one.

    python benchmarks/batched_serving.py --checkpoint ck/v1/Transfer/reactvla-small

1. Throughput. A ``PolicyServer`` in this process on loopback; N client threads, each a
   ``remote`` session of its own (episode seed i, its own first observation), calling
   ``infer`` back to back. For each N the server runs unbatched (``--max-batch 1``: one
   forward pass per request, as before batching) and batched (``--max-batch N``), in
   interleaved rounds. Reported: observations/s over all clients, per-call latency (median
   and p95, end to end), and the mean batch of the forward passes.
2. Rewards. The same episodes played by ``--workers N --shared-policy`` (one policy, its
   passes batched and padded to N rows) and by one worker in-process with the same padding
   (``--policy-kwargs batch_rows=N``), which must agree episode for episode; and against one
   worker without padding, which agrees to rounding only.

Without ``--checkpoint`` the policy is a randomly initialised small ReactVLA (fine for
throughput; its rewards say nothing).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from policy_latency import random_checkpoint  # noqa: E402
from stamp import stamp  # noqa: E402

from reactvla_bench.evaluate import RunConfig, evaluate  # noqa: E402
from reactvla_bench.policies.base import TaskSpec  # noqa: E402
from reactvla_bench.policies.remote.policy import RemotePolicy  # noqa: E402
from reactvla_bench.registry import make_policy  # noqa: E402
from reactvla_bench.serving.server import PolicyServer  # noqa: E402


def first_observations(env_id: str, kwargs: dict, count: int):
    env = gym.make(env_id, **kwargs)
    out = []
    for seed in range(count):
        obs, _ = env.reset(seed=1000 + seed)
        task = TaskSpec(env_id, env.unwrapped.instruction, env.observation_space,
                        env.action_space, 50.0, seed=1000 + seed)
        out.append((task, copy.deepcopy(obs)))
    env.close()
    return out


def one_round(checkpoint: str, starts, clients: int, max_batch: int, calls: int,
              wait_ms: float) -> dict:
    """N clients calling back to back: observations/s, latencies (ms), batch sizes."""
    server = PolicyServer(lambda: make_policy("reactvla", checkpoint=checkpoint), "reactvla",
                          port=0, max_clients=clients, max_batch=max_batch,
                          max_wait_ms=wait_ms, log=lambda line: None)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    sessions = [RemotePolicy(url=server.url) for _ in range(clients)]
    for session, (task, _) in zip(sessions, starts, strict=False):
        session.reset(task)
    latencies: list[float] = []
    sizes: list[int] = []
    lock = threading.Lock()
    barrier = threading.Barrier(clients + 1)

    def client(i: int) -> None:
        session, obs = sessions[i], starts[i][1]
        session.infer(obs)  # a warm-up call each
        barrier.wait()
        mine, batch = [], []
        for _ in range(calls):
            began = time.perf_counter()
            session.infer(obs)
            mine.append(1000.0 * (time.perf_counter() - began))
            batch.append(session.last_batch_size)
        with lock:
            latencies.extend(mine)
            sizes.extend(batch)

    workers = [threading.Thread(target=client, args=(i,)) for i in range(clients)]
    for worker in workers:
        worker.start()
    barrier.wait()
    began = time.perf_counter()
    for worker in workers:
        worker.join()
    elapsed = time.perf_counter() - began
    for session in sessions:
        session.close()
    server.shutdown()
    thread.join(timeout=10)
    return {"obs_per_s": clients * calls / elapsed, "latencies": latencies, "sizes": sizes}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="a ReactVLA checkpoint folder")
    parser.add_argument("--env", default="RoboIMI-Transfer-v1")
    parser.add_argument("--clients", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--calls", type=int, default=30, help="timed calls per client")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds")
    parser.add_argument("--wait-ms", type=float, default=10.0, help="--max-wait-ms")
    parser.add_argument("--episodes", type=int, default=8, help="episodes of the reward check")
    parser.add_argument("--max-steps", type=int, default=200)
    parser.add_argument("--skip-rewards", action="store_true")
    args = parser.parse_args()
    import torch

    checkpoint = args.checkpoint
    if checkpoint is None:
        checkpoint = tempfile.mkdtemp(prefix="batched-serving-")
        env = gym.make(args.env)
        random_checkpoint("reactvla", "small", env, env.unwrapped.instruction, checkpoint)
        env.close()
    policy = make_policy("reactvla", checkpoint=checkpoint)
    kwargs = {**policy.env_kwargs, "obs_mode": "pixels" if policy.uses_images else "state"}
    starts = first_observations(args.env, kwargs, max(args.clients))
    print(stamp("batched serving", f"{args.env}", f"ReactVLA {policy.config.name} "
                f"({policy.num_parameters() / 1e6:.1f}M parameters, "
                f"{policy.inference_steps} steps)", f"torch {torch.__version__} "
                f"({torch.get_num_threads()} threads)", f"{args.calls} calls per client, "
                f"{args.rounds} rounds, max wait {args.wait_ms:g} ms"))
    results: dict = {}
    for _ in range(args.rounds):
        for clients in args.clients:
            for batched in (False, True)[: 1 if clients == 1 else 2]:  # 1: the same server
                outcome = one_round(checkpoint, starts, clients, clients if batched else 1,
                                    args.calls, args.wait_ms)
                entry = results.setdefault((clients, batched), {"rate": [], "lat": [],
                                                                "sizes": []})
                entry["rate"].append(outcome["obs_per_s"])
                entry["lat"] += outcome["latencies"]
                entry["sizes"] += outcome["sizes"]
    print("| clients | server | obs/s | vs unbatched | latency median ms | p95 ms | "
          "mean batch |")
    print("|---:|---|---:|---:|---:|---:|---:|")
    for clients in args.clients:
        base = statistics.median(results[(clients, False)]["rate"])
        for batched in (False, True)[: 1 if clients == 1 else 2]:
            entry = results[(clients, batched)]
            rate = statistics.median(entry["rate"])
            print(f"| {clients} | {'batched' if batched else 'unbatched'} | {rate:.1f} | "
                  f"{rate / base:.2f}x | {statistics.median(entry['lat']):.1f} | "
                  f"{np.percentile(entry['lat'], 95):.1f} | "
                  f"{statistics.mean(entry['sizes']):.2f} |")
    if args.skip_rewards:
        return
    common = dict(policy="reactvla", checkpoint=checkpoint, env_id=args.env,
                  episodes=args.episodes, seed=1000, max_steps=args.max_steps)
    folder = Path(tempfile.mkdtemp(prefix="batched-rewards-"))

    def rewards(name: str, **settings) -> dict:
        report = evaluate(RunConfig(out=str(folder / f"{name}.csv"), **{**common, **settings}))
        return {row["seed"]: row for row in report.rows}

    def outcome(row: dict) -> tuple:
        return row["cumulative_reward"], row["success"], row["steps"]

    plain = rewards("alone")
    for clients in args.clients:
        if clients == 1:
            continue
        # the served policy pads every pass to `clients` rows: one client alone with the
        # same padding is the unbatched run it must equal bit for bit
        alone = rewards(f"alone{clients}", policy_kwargs={"batch_rows": clients})
        shared = rewards(f"shared{clients}", workers=clients, shared_policy=True,
                         batch_wait_ms=args.wait_ms)
        same = sum(outcome(row) == outcome(alone[seed]) for seed, row in shared.items())
        unpadded = sum(outcome(row) == outcome(plain[seed]) for seed, row in shared.items())
        batch = statistics.mean(float(row["server_batch_mean"]) for row in shared.values())
        print(f"rewards, {clients} workers sharing one batched policy (mean batch {batch:.2f}):"
              f" {same} of {len(shared)} episodes the same reward, success and steps as one "
              f"in-process with batch_rows={clients}; {unpadded} of {len(shared)} as one "
              f"in-process without padding. Rewards "
              f"{[round(float(shared[k]['cumulative_reward']), 1) for k in sorted(shared)]}")


if __name__ == "__main__":
    main()
