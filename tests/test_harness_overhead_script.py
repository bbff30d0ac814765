"""``benchmarks/harness_overhead.py`` end to end at a toy size: the table of every executor
asked for, and ``--replay`` playing each seed's recorded episode back step for step (the
same steps, no physics between them). Its shares are measurements, not checked here."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "harness_overhead.py"


def table(*extra: str) -> dict[str, list[str]]:
    done = subprocess.run([sys.executable, str(SCRIPT), "--env", "RoboIMI-PickJump-v1",
                           "--executors", "sync", "async", "--chunk", "4", "--episodes", "2",
                           *extra], capture_output=True, text=True, timeout=600,
                          env={**os.environ, "MUJOCO_GL": "egl"})
    assert done.returncode == 0, done.stderr[-2000:]
    rows = {}
    for line in done.stdout.splitlines():
        cells = [cell.strip() for cell in line.split("|")[1:-1]]
        if cells and cells[0] in ("sync", "async"):
            rows[cells[0]] = cells
    return rows


def test_the_table_and_its_replay_play_the_same_steps():
    measured, replayed = table(), table("--replay")
    assert set(measured) == set(replayed) == {"sync", "async"}
    for name in measured:
        # the hold policy plays each seed's whole episode: the replay has its very steps
        assert measured[name][1] == replayed[name][1] and int(measured[name][1]) > 0


def test_a_replay_returns_the_recording_whatever_the_actions():
    import gymnasium as gym
    import numpy as np

    sys.path.insert(0, str(SCRIPT.parent))
    try:
        from harness_overhead import Replay
    finally:
        sys.path.remove(str(SCRIPT.parent))
    import reactvla_bench  # noqa: F401  (registers the envs)

    env = Replay(gym.make("RoboIMI-PickJump-v1", obs_mode="state", max_episode_steps=30))
    first, _ = env.reset(seed=3)
    tape = env.tapes[3][1]
    assert len(tape) == 30 and tape[-1][3]  # recorded to the step limit
    rng = np.random.default_rng(0)
    for k in range(30):  # any action: the recorded step
        assert env.step(rng.uniform(-1, 1, 16)) is tape[k]
    again, _ = env.reset(seed=3)  # the same seed: the same recording, not a new one
    np.testing.assert_array_equal(again["state"], first["state"])
    assert env.tapes[3][1] is tape and env.step(None) is tape[0]
    env.close()
