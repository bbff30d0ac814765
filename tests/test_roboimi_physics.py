"""The MJCF itself: every scene compiles and runs warning-free under control noise, and the
servos track targets without oscillating."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from reactvla_bench.envs.roboimi import TASKS

SCENES = sorted(TASKS)


@pytest.mark.parametrize("task", SCENES)
def test_scene_runs_a_second_under_control_noise_without_warnings(task):
    model = mujoco.MjModel.from_xml_path(str(TASKS[task].xml_path()))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    rng = np.random.default_rng(0)
    low, high = model.actuator_ctrlrange.T
    home = data.ctrl.copy()
    for _ in range(round(1.0 / model.opt.timestep)):
        data.ctrl[:] = np.clip(home + rng.normal(0, 0.05, model.nu) * (high - low), low, high)
        mujoco.mj_step(model, data)
    assert all(w.number == 0 for w in data.warning), [
        mujoco.mjtWarning(i).name for i, w in enumerate(data.warning) if w.number
    ]


@pytest.mark.parametrize("task", SCENES)
def test_home_keyframe_is_at_rest(task):
    """Gravity compensation and the home targets hold the arms still."""
    model = mujoco.MjModel.from_xml_path(str(TASKS[task].xml_path()))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    start = data.qpos.copy()
    mujoco.mj_step(model, data, nstep=500)
    arm_dofs = [model.jnt_qposadr[j] for j in range(model.njnt)
                if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    np.testing.assert_allclose(data.qpos[arm_dofs], start[arm_dofs], atol=1e-4)


@pytest.mark.parametrize("joint", [0, 1, 3, 5, 6])
def test_servo_step_response_is_damped(make_env, joint):
    env = make_env("RoboIMI-Transfer-v0", obs_mode="state")
    obs, _ = env.reset(seed=0)
    target = obs["state"].copy()
    target[joint] += 0.2
    trace = []
    for _ in range(50):  # 1 s
        obs, *_ = env.step(target)
        trace.append(obs["state"][joint] - target[joint] + 0.2)
    trace = np.array(trace)
    assert trace.max() < 0.2 * 1.05, "more than 5% overshoot"
    assert abs(trace[-1] - 0.2) < 2e-3, "does not settle within 1 s"
    assert np.argmax(trace > 0.18) <= 15, "slower than 0.3 s to 90%"


def test_gripper_opens_and_closes(make_env):
    env = make_env("RoboIMI-Transfer-v0", obs_mode="state")
    obs, _ = env.reset(seed=0)
    assert obs["state"][7] == pytest.approx(1.0, abs=1e-3)
    command = obs["state"].copy()
    command[[7, 15]] = 0.0
    for _ in range(25):
        obs, *_ = env.step(command)
    assert obs["state"][7] < 0.01 and obs["state"][15] < 0.01
