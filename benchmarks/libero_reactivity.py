"""LIBERO-Spatial in the reactivity benchmark: a replayed scripted pick-and-place at 0, 100
and 200 ms of simulated latency.

    python benchmarks/libero_reactivity.py --episodes 5 --out libero_reactivity.csv

LIBERO's demonstrations cannot be downloaded everywhere, so the replayed policy's actions
come from the scripted pick-and-place of ``libero_scripted_check.py`` (privileged object
positions), recorded on the episodes the run plans (task 0, the lerobot protocol: seed
1000 + i from initial state i) into an HDF5 file that ``--policy replay`` reads. The sweep
then goes through the benchmark's library entry point (``evaluate``), the hold and async
executors at each latency, the plan replayed one action per call and in chunks of ten,
every point on the same episodes, and prints the reactivity table. A replayed plan is open
loop: it shows what latency costs a policy that cannot react, within LIBERO's own step
limit (280 steps at 20 Hz).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import h5py
import numpy as np
from stamp import stamp

import reactvla_bench  # noqa: F401 - registers the envs
from reactvla_bench.evaluate import RunConfig, evaluate
from reactvla_bench.harness import Timing
from reactvla_bench.leaderboard import to_markdown
from reactvla_bench.plan import plan_run
from reactvla_bench.reactivity import reactivity_table

sys.path.insert(0, str(Path(__file__).resolve().parent))
from libero_scripted_check import PickAndPlace  # noqa: E402

ENV = "LIBERO-Spatial-v0"


class Recording(gym.Wrapper):
    """Keeps every action sent to the env."""

    def reset(self, **kwargs):
        self.actions = []
        return self.env.reset(**kwargs)

    def step(self, action):
        self.actions.append(np.asarray(action, np.float32))
        return self.env.step(action)


def record(config: RunConfig, path: Path) -> int:
    """The scripted actions of every planned episode, by seed; the successes."""
    plan = plan_run(RunConfig(**{**config.__dict__, "checkpoint": None}))
    successes = 0
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as file:
        data = file.create_group("data")
        for episode in plan.episodes:
            env = Recording(gym.make(ENV, obs_mode="state", **episode.env_kwargs))
            env.reset(seed=episode.seed, options=episode.reset_options)
            script = PickAndPlace(env)
            try:
                ok = script.run()
            except TimeoutError:
                ok = False
            successes += ok
            group = data.create_group(f"demo_{episode.index}")
            group.create_dataset("actions", data=np.stack(env.actions))
            group.attrs.update(seed=episode.seed, success=ok)
            env.close()
            print(f"recorded seed {episode.seed} (initial state {episode.init_state_id}): "
                  f"{len(env.actions)} steps, success {ok}", flush=True)
    return successes


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--latencies", default="0,100,200", help="ms")
    parser.add_argument("--executors", nargs="+", default=["hold", "async"])
    parser.add_argument("--chunks", type=int, nargs="+", default=[1, 10],
                        help="recorded actions per call")
    parser.add_argument("--out", default="libero_reactivity.csv")
    parser.add_argument("--demos", default="libero_scripted_demos.hdf5")
    args = parser.parse_args()
    print(stamp(f"{ENV} reactivity, replayed scripted pick-and-place, task 0, "
                f"{args.episodes} episodes"))
    base = RunConfig(policy="replay", env_id=ENV, out=args.out, checkpoint=args.demos,
                     episodes=args.episodes, task_ids=(0,))
    if not Path(args.demos).is_file():
        print(f"{record(base, Path(args.demos))}/{args.episodes} scripted episodes succeed")
    rows = []
    for chunk in args.chunks:
        for executor in args.executors:
            for latency in args.latencies.split(","):
                config = RunConfig(**{**base.__dict__, "policy_kwargs": {"chunk": chunk},
                                      "timing": Timing(executor=executor,
                                                       latency=f"ms:{float(latency):g}")})
                rows += evaluate(config).rows
    print(to_markdown(reactivity_table(rows)))
    errors = [row for row in rows if row.get("error")]
    for row in errors[:3]:
        print(f"error (seed {row['seed']}): {row['error']}", file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    raise SystemExit(main())
