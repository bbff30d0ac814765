"""Share of wall time the harness itself costs, outside ``env.step`` and ``infer``.

    python benchmarks/harness_overhead.py --episodes 10
    python benchmarks/harness_overhead.py --executors sync hold async ensemble blend \
        --latency ms:100 --chunk 10

Runs the ``hold`` policy (the cheapest possible policy) in ``obs_mode="state"`` through the
real harness loop (``reactvla_bench.harness.run_episode``) and splits each episode's wall time
into env steps, env resets, inference calls (with the executor's own work around them:
RTC's prefix and weights are charged to its calls) and the rest: the harness's queueing,
bookkeeping and per-episode metrics (``motion.py``, the suite's reaction time; their share
is also printed on its own, "of it metrics").
Goal (the harness issue): under 2% outside env.step and infer; the reactivity issue asks the
same with an executor in the loop and disturbances on (``--env RoboIMI-PickJump-v1``: its
jump is drawn by the env at each reset). Both shares are printed: with the reset counted
as the harness's ("+ reset") and without. With ``--executors`` each executor is measured on the
same episodes, interleaved episode by episode so that a change in the machine's load falls
on all of them alike; ``--chunk`` makes the policy return chunks (``hold`` repeats its
command K times).

``--replay`` plays each seed's episode back from a recording of the env's own outputs (made
once, with the hold action), whatever the actions: no physics runs between two steps, so
the harness's code and data stay in the CPU's caches. Its "us per step" beside the same
column of a run without ``--replay`` separates what the harness's own work costs from what
it costs after each physics step has evicted it (the shares mean nothing there: the env
step costs next to nothing).
"""

from __future__ import annotations

import argparse
import platform
from datetime import datetime, timezone

import gymnasium as gym
import numpy as np

import reactvla_bench
from reactvla_bench.harness import Timing, run_episode
from reactvla_bench.policies.base import traits_of
from reactvla_bench.registry import make_policy, suite_for


class ChunkedHold:
    """The hold policy's command, K times: the cheapest policy that returns chunks."""

    reference = True

    def __init__(self, chunk: int):
        self.policy, self.chunk = make_policy("hold"), chunk

    def reset(self, task):
        self.policy.reset(task)

    def infer(self, obs):
        return np.repeat(self.policy.infer(obs), self.chunk, axis=0)

    # the guided and sampled inference of rtc, hard and bid, as cheap: the harness's share
    # is what is measured, not the policy's
    def infer_guided(self, obs, prefix, weights, max_guidance, guidance="capped"):
        return self.infer(obs)

    def infer_samples(self, obs, n):
        return np.repeat(self.infer(obs)[None], n, axis=0)


class Replay(gym.Wrapper):
    """Each seed's episode of the env, recorded once with the hold action and then played
    back whatever the actions (``--replay``)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.tapes: dict = {}
        self.tape: list = []
        self.at = 0

    def reset(self, *, seed=None, options=None):
        first = self.env.reset(seed=seed, options=options)
        if seed not in self.tapes:
            tape, hold = [], self.env.unwrapped.hold_action()
            while not tape or not (tape[-1][2] or tape[-1][3]):
                tape.append(self.env.step(hold))
            self.tapes[seed] = (first, tape)
        first, self.tape = self.tapes[seed]
        self.at = 0
        return first

    def step(self, action):
        self.at += 1
        return self.tape[self.at - 1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="RoboIMI-Transfer-v0")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--executors", nargs="+", default=["sync"])
    parser.add_argument("--latency", default="ms:100", help="for the executors but sync")
    parser.add_argument("--chunk", type=int, default=1)
    parser.add_argument("--replay", action="store_true",
                        help="play recorded episodes back: the harness with warm caches")
    args = parser.parse_args()
    env = gym.make(args.env, obs_mode="state")
    if args.replay:
        env = Replay(env)
    policy = ChunkedHold(args.chunk)
    timings = {name: Timing(executor=name, latency="" if name == "sync" else args.latency)
               for name in args.executors}
    # wall, step, reset, infer, steps, metrics
    totals = {name: [0.0, 0.0, 0.0, 0.0, 0, 0.0] for name in timings}
    # built once and reset each episode, as the runner does (build.Player), which also
    # looks up the suite and reads the policy's traits once per run
    executors = {name: timing.executor_spec.build() for name, timing in timings.items()}
    once = {"suite": suite_for(args.env), "traits": traits_of(policy)}
    for name, timing in timings.items():
        run_episode(env, policy, args.env, 0, timing, executor=executors[name], **once)  # warm-up
    for episode in range(args.episodes):
        for name, timing in timings.items():
            outcome = run_episode(env, policy, args.env, episode, timing,
                                  executor=executors[name], **once)
            total = totals[name]
            total[0] += outcome.wall_s
            total[1] += outcome.env_step_s
            total[2] += getattr(outcome, "env_reset_s", 0.0)  # 0 in versions before it
            total[3] += sum(outcome.latencies_s)
            total[4] += outcome.steps
            total[5] += getattr(outcome, "metrics_s", 0.0)  # 0 in versions before it
    env.close()
    print(f"# harness overhead, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, "
          f"{platform.node()}, reactvla-bench {reactvla_bench.__version__}")
    print(f"{args.env}, hold policy (chunk {args.chunk}), obs_mode=state, {args.episodes} "
          f"episodes per executor (latency {args.latency} for all but sync)"
          + (", played back from recordings (--replay: warm caches, shares meaningless)"
             if args.replay else ""))
    print("| executor | steps | wall s | env.step | env.reset | infer | harness | of it metrics "
          "| us per step | harness + reset |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, (wall, step, reset, infer, steps, metrics) in totals.items():
        other = wall - step - reset - infer
        print(f"| {timings[name].executor} | {steps} | {wall:.2f} | {step / wall:.1%} | "
              f"{reset / wall:.1%} | {infer / wall:.1%} | {other / wall:.2%} | "
              f"{metrics / wall:.2%} | {1e6 * other / steps:.1f} | "
              f"{(other + reset) / wall:.2%} |")
    print("harness: the share of wall time outside env.step, env.reset and infer (goal < 2%); "
          "of it metrics: the execution metrics and the reaction time after each episode")


if __name__ == "__main__":
    main()
