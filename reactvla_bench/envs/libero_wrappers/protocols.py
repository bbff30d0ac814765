"""The LIBERO suites and the two evaluation protocols VLA papers use.

``lerobot``: SmolVLA's pipeline as LeRobot runs it (``lerobot/envs/libero.py``:
``TASK_SUITE_MAX_STEPS`` 280/280/300/520/400 and ``num_steps_wait`` 10;
``lerobot/configs/eval.py``: seeds from 1000; ``docs/source/libero.mdx``: 10 episodes per
task). ``openvla``: the OpenVLA / openpi / vla-evaluation-harness convention
(``openvla/experiments/robot/libero/run_libero_eval.py``, ``openpi/examples/libero/main.py``,
``vla_eval/benchmarks/libero/benchmark.py``: max steps 220/280/300/520/400, 10 no-op steps
before the policy acts, 50 trials per task, one env per task seeded once (OpenVLA 0,
openpi and the harness 7) and reset without a seed before each episode: a random stream
through the task's episodes). ``openvla-fixed``: the same, but each episode seeded with 7
and reset as a fresh env's first reset, so any episode plays alone.

The suites' step limits come from the longest training demonstration of each suite (193,
254, 270, 505, 373 steps, as the comments in those files say), with margin.
"""

from __future__ import annotations

import dataclasses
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
    follows: str = ""  # the reference and version whose evaluation it reproduces
    # True: each task's episodes are played in order in one env seeded once, with
    # ``first_seed``, when it is built, so that the fixtures (model fields the initial
    # states do not hold) vary from episode to episode along one random stream, as in the
    # reference scripts; False: every reset is a function of its own seed alone
    stream: bool = False
    # LeRobot's LiberoEnv resets its OffScreenRenderEnv once when it builds it, before the
    # first seeded reset: every episode then draws its fixtures with one more copy of the
    # task's samplers in LIBERO's list than a fresh env's first reset does
    build_reset: bool = False
    image_size: int = 256  # the camera resolution its reference renders at

    def seed(self, episode: int) -> int:
        return self.first_seed if self.same_seed else self.first_seed + episode


# run_libero_eval.py / openpi main.py / vla-eval MAX_STEP_MAPPING
OPENVLA_MAX_STEPS = {"libero_spatial": 220, "libero_object": 280, "libero_goal": 300,
                     "libero_10": 520, "libero_90": 400}

PROTOCOLS = {
    "lerobot": Protocol(
        name="lerobot",
        # lerobot/envs/libero.py TASK_SUITE_MAX_STEPS
        max_steps={"libero_spatial": 280, "libero_object": 280, "libero_goal": 300,
                   "libero_10": 520, "libero_90": 400},
        settle_steps=10,  # LiberoEnv(num_steps_wait=10)
        episodes_per_task=10,  # docs/source/libero.mdx: 10 episodes per task
        first_seed=1000,  # EvalPipelineConfig.seed = 1000, one seed per episode
        same_seed=False,
        # LeRobot 0.4.4 (PyPI): LiberoEnv renders at its class default, 256 px (its config's
        # 360 reaches the simulator only from commit 919184d6f, April 2026, after 0.4.4), and
        # builds its OffScreenRenderEnv with one reset before the per-episode seed + reset;
        # that reset precedes the seed, so it does not change an episode. The tests read
        # these constants from the installed LeRobot (tests/test_libero_protocol.py).
        follows="lerobot 0.4.4",
        # with eval.batch_size >= n_episodes (its default 50), each episode is the first of
        # an env of its own: built, reset once (_make_envs_task), then seeded and reset
        build_reset=True,
    ),
    "openvla": Protocol(
        name="openvla",
        # run_libero_eval.py / openpi main.py / vla-eval MAX_STEP_MAPPING
        max_steps=OPENVLA_MAX_STEPS,
        settle_steps=10,  # num_steps_wait = 10
        episodes_per_task=50,  # num_trials_per_task = 50
        # OpenVLA's libero_utils.get_libero_env: env = OffScreenRenderEnv(...); env.seed(0),
        # once per task, then one env.reset() per episode, never seeded again
        first_seed=0,
        same_seed=True,
        follows="openvla run_libero_eval.py (env.seed(0) once per task env)",
        stream=True,
    ),
}


# openvla's constants, but every episode seeded with 7 and reset as the first reset of a
# fresh env: any episode can be played alone, in any worker (the fixtures are the same in
# all 50)
PROTOCOLS["openvla-fixed"] = dataclasses.replace(
    PROTOCOLS["openvla"], name="openvla-fixed", first_seed=7, stream=False,
    follows="openvla, each episode alone")

# LeRobot's main branch since commit 919184d6f (2026-04-09) passes its LIBERO config's
# 360 x 360 to the env (lerobot/envs/configs.py, LiberoEnv.observation_height/width); the
# rest of its evaluation is 0.4.4's (the build reset moved to the first use, unchanged)
PROTOCOLS["lerobot-360"] = dataclasses.replace(
    PROTOCOLS["lerobot"], name="lerobot-360", image_size=360,
    follows="lerobot main since 919184d6f (360 px)")


def get_protocol(name: str) -> Protocol:
    if name not in PROTOCOLS:
        raise ValueError(f"unknown LIBERO protocol {name!r}; choose one of {sorted(PROTOCOLS)}")
    return PROTOCOLS[name]
