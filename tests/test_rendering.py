"""Cameras render real pixels, quality switches shadows, and no EGL error at exit."""

from __future__ import annotations

import subprocess
import sys

import numpy as np


def test_cameras_see_the_scene(make_env):
    env = make_env("RoboIMI-Transfer-v0", obs_mode="pixels", image_size=64)
    obs, _ = env.reset(seed=0)
    for camera, image in obs["images"].items():
        assert image.dtype == np.uint8 and image.shape == (64, 64, 3)
        assert image.std() > 5, f"{camera} is blank"
    assert not np.array_equal(obs["images"]["left_wrist"], obs["images"]["right_wrist"])


def test_high_quality_differs_from_fast(make_env):
    fast = make_env("RoboIMI-Transfer-v0", obs_mode="pixels", image_size=64)
    high = make_env("RoboIMI-Transfer-v0", obs_mode="pixels", image_size=64,
                    render_quality="high")
    a = fast.reset(seed=0)[0]["images"]["top"]
    b = high.reset(seed=0)[0]["images"]["top"]
    assert not np.array_equal(a, b)  # shadows change the picture


EXIT_SCRIPT = """
import gymnasium as gym
import reactvla_bench
env = gym.make("RoboIMI-PegSocket-v0", obs_mode="pixels", image_size=32,
               render_mode="rgb_array", render_size=(32, 32))
env.reset(seed=0)
env.render()
{close}
print("done")
"""


def run_script(close: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", EXIT_SCRIPT.format(close=close)],
                          capture_output=True, text=True, timeout=120,
                          env={**__import__("os").environ, "MUJOCO_GL": "egl"})


def test_no_egl_error_at_exit_after_close():
    out = run_script("env.close()")
    assert out.returncode == 0 and out.stdout.strip() == "done"
    assert "EGLError" not in out.stderr and "Traceback" not in out.stderr, out.stderr


def test_no_egl_error_at_exit_even_without_close():
    out = run_script("")
    assert out.returncode == 0 and out.stdout.strip() == "done"
    assert "EGLError" not in out.stderr and "Traceback" not in out.stderr, out.stderr
