"""The LIBERO suites and the two evaluation protocols VLA papers use.

``lerobot``: SmolVLA's pipeline as LeRobot runs it (``lerobot/envs/libero.py``:
``TASK_SUITE_MAX_STEPS`` 280/280/300/520/400 and ``num_steps_wait`` 10;
``lerobot/configs/eval.py``: seeds from 1000; ``docs/source/libero.mdx``: 10 episodes per
task). ``openvla``: the OpenVLA / openpi / vla-evaluation-harness convention
(``openvla/experiments/robot/libero/run_libero_eval.py``, ``openpi/examples/libero/main.py``,
``vla_eval/benchmarks/libero/benchmark.py``: max steps 220/280/300/520/400, 10 no-op steps
before the policy acts, 50 trials per task, seed 7 for the whole run).

The suites' step limits come from the longest training demonstration of each suite (193,
254, 270, 505, 373 steps, as the comments in those files say), with margin.
"""

from __future__ import annotations

from dataclasses import dataclass

# env id -> LIBERO benchmark name (libero/libero/benchmark/__init__.py)
SUITES = {
    "LIBERO-Spatial-v0": "libero_spatial",
    "LIBERO-Object-v0": "libero_object",
    "LIBERO-Goal-v0": "libero_goal",
    "LIBERO-Long-v0": "libero_10",
    "LIBERO-90-v0": "libero_90",
}

# suite -> number of tasks (libero/libero/benchmark/libero_suite_task_map.py)
SUITE_TASKS = {"libero_spatial": 10, "libero_object": 10, "libero_goal": 10, "libero_10": 10,
               "libero_90": 90}

# The no-op that lets objects settle after set_init_state: no motion, gripper open
# (get_libero_dummy_action in LeRobot and OpenVLA: [0, 0, 0, 0, 0, 0, -1]).
SETTLE_ACTION = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0)
INIT_STATES_PER_TASK = 50  # every LIBERO task ships 50 fixed initial states


@dataclass(frozen=True)
class Protocol:
    name: str
    max_steps: dict[str, int]  # suite -> policy steps per episode (settle steps not counted)
    settle_steps: int
    episodes_per_task: int
    first_seed: int
    same_seed: bool  # one seed for every episode (the seed cannot then index init states)

    def seed(self, episode: int) -> int:
        return self.first_seed if self.same_seed else self.first_seed + episode


PROTOCOLS = {
    "lerobot": Protocol(
        name="lerobot",
        # lerobot/envs/libero.py TASK_SUITE_MAX_STEPS
        max_steps={"libero_spatial": 280, "libero_object": 280, "libero_goal": 300,
                   "libero_10": 520, "libero_90": 400},
        settle_steps=10,  # LiberoEnv(num_steps_wait=10)
        episodes_per_task=10,  # docs/source/libero.mdx: 10 episodes per task
        first_seed=1000,  # EvalConfig.seed = 1000, one seed per episode
        same_seed=False,
    ),
    "openvla": Protocol(
        name="openvla",
        # run_libero_eval.py / openpi main.py / vla-eval MAX_STEP_MAPPING
        max_steps={"libero_spatial": 220, "libero_object": 280, "libero_goal": 300,
                   "libero_10": 520, "libero_90": 400},
        settle_steps=10,  # num_steps_wait = 10
        episodes_per_task=50,  # num_trials_per_task = 50
        first_seed=7,  # seed = 7 for the whole run
        same_seed=True,
    ),
}


def get_protocol(name: str) -> Protocol:
    if name not in PROTOCOLS:
        raise ValueError(f"unknown LIBERO protocol {name!r}; choose one of {sorted(PROTOCOLS)}")
    return PROTOCOLS[name]
