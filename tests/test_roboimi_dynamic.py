"""The dynamic RoboIMI tasks (issue 31, step E): their disturbances as the env applies them,
action noise, and the replanning expert (equal to the phase-start expert when nothing moves,
successful on calibration seeds, and the plan-once contrast that a jump defeats)."""

from __future__ import annotations

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest

from reactvla_bench.harness import Timing, run_episode
from reactvla_bench.registry import layouts, make_expert_for, make_policy, suite_for

DYNAMIC = ("RoboIMI-PickJump-v1", "RoboIMI-Catch-v1", "RoboIMI-TransferJump-v1",
           "RoboIMI-PegMoving-v1")
PICK, CATCH, TRANSFER_JUMP, PEG_MOVING = DYNAMIC
CALIBRATION_SEEDS = (2000, 2001, 2002, 2003, 2004)  # of 2000..2049; never the test seeds


def hold_steps(env, steps: int) -> list[tuple[np.ndarray, dict]]:
    """Step with the hold action: (env_state, info) after each step."""
    out = []
    for _ in range(steps):
        obs, _, _, _, info = env.step(env.unwrapped.hold_action())
        out.append((np.asarray(obs["env_state"], dtype=float), info))
    return out


# ---------------------------------------------------------------------- the disturbances

def test_a_jump_moves_the_box_by_its_displacement_at_its_step(make_env):
    env = make_env(PICK, obs_mode="state")
    jump = {"kind": "jump", "step": 45, "dx": -0.02, "dy": 0.05}
    obs, info = env.reset(seed=3, options={"disturbance": jump})
    assert "disturbance" not in info and env.unwrapped.disturbance == jump
    start = np.asarray(obs["env_state"][:3], dtype=float)
    steps = hold_steps(env, 60)
    fired = [t for t, (_, info) in enumerate(steps) if "disturbance" in info]
    assert fired == [45]  # the (k+1)-th step, counted from 0
    assert steps[45][1]["disturbance"] == jump
    np.testing.assert_allclose(steps[44][0][:3], start, atol=3e-4)  # at rest (settled)
    np.testing.assert_allclose(steps[45][0][:3] - steps[44][0][:3], [-0.02, 0.05, 0.0],
                               atol=1e-3)
    np.testing.assert_allclose(steps[59][0][:3], steps[45][0][:3], atol=1e-3)  # still


def test_a_roll_starts_at_its_step_with_its_speed(make_env):
    env = make_env(CATCH, obs_mode="state")
    roll = {"kind": "roll", "step": 20, "vy": -0.1, "y0": 0.12}
    obs, _ = env.reset(seed=3, options={"disturbance": roll})
    assert obs["env_state"][1] == pytest.approx(0.12)
    steps = hold_steps(env, 45)
    assert [t for t, (_, info) in enumerate(steps) if "disturbance" in info] == [20]
    assert abs(steps[19][0][1] - 0.12) < 1e-4  # at rest before
    speed = (steps[44][0][1] - steps[24][0][1]) / (20 / 50)  # m/s over 0.4 s
    assert speed == pytest.approx(-0.1, rel=0.1)  # rolling friction takes a little
    assert abs(steps[44][0][0] - steps[19][0][0]) < 2e-3  # along y only


def test_the_socket_moves_along_its_track(make_env):
    from reactvla_bench.envs.roboimi.disturbances import track_offset

    env = make_env(PEG_MOVING, obs_mode="state")
    track = {"kind": "track", "step": 0, "ay": 0.03, "period_y": 2.0, "phase_y": 0.0,
             "az": 0.02, "period_z": 4.0, "phase_z": 1.0}
    obs, _ = env.reset(seed=3, options={"disturbance": track})
    centre = env.unwrapped.task.centre.copy()
    assert np.all(centre >= [-0.14, -0.05, 0.22]) and np.all(centre <= [-0.04, 0.05, 0.28])
    np.testing.assert_allclose(obs["env_state"][7:10], centre + [0, 0, 0.02 * np.sin(1.0)],
                               atol=1e-6)
    for t, (state, _) in enumerate(hold_steps(env, 60), start=1):
        dy, dz = track_offset(track, t / 50)
        np.testing.assert_allclose(state[7:10], centre + [0.0, dy, dz], atol=1e-6)
        np.testing.assert_allclose(state[10:14], [1.0, 0.0, 0.0, 0.0])
    still, _ = env.reset(seed=3, options={"disturbance": None})  # no track: it hangs still
    hold_steps(env, 5)
    np.testing.assert_allclose(env.unwrapped.object_poses()[7:10], still["env_state"][7:10])


@pytest.mark.parametrize("env_id", DYNAMIC)
def test_without_the_option_a_dynamic_task_draws_what_the_suite_plans(make_env, env_id):
    """An env used alone (gym.make, collect) plays the disturbance the harness would."""
    from reactvla_bench.suites import PlanSettings

    env = make_env(env_id, obs_mode="state")
    episode = suite_for(env_id).plan(PlanSettings(env_id=env_id, episodes=1, seed=2007))[0]
    env.reset(seed=2007)
    assert env.unwrapped.disturbance == episode.disturbance is not None
    env.reset(seed=2007, options={"disturbance": None})
    assert env.unwrapped.disturbance is None


def test_a_dynamic_task_undisturbed_is_its_static_twin(make_env):
    """TransferJump with no disturbance is Transfer v1 bit for bit (the same scene, physics
    and reward), and a static task's None option changes nothing."""
    twin = make_env("RoboIMI-Transfer-v1", obs_mode="state")
    jump = make_env(TRANSFER_JUMP, obs_mode="state")
    plain = make_env("RoboIMI-Transfer-v1", obs_mode="state")
    actions = np.random.default_rng(0).uniform(twin.action_space.low, twin.action_space.high,
                                               size=(30, 16)).astype(np.float32)
    a, _ = twin.reset(seed=5)
    b, _ = jump.reset(seed=5, options={"disturbance": None})
    c, _ = plain.reset(seed=5, options={"disturbance": None})
    for action in actions:
        for x, y in ((a, b), (a, c)):
            np.testing.assert_array_equal(x["state"], y["state"])
            np.testing.assert_array_equal(x["env_state"], y["env_state"])
        a, ra, *_ = twin.step(action)
        b, rb, *_ = jump.step(action)
        c, rc, *_ = plain.step(action)
        assert ra == rb == rc


def test_a_copy_keeps_the_disturbance_to_come(make_env):
    env = make_env(PICK, obs_mode="state")
    env.reset(seed=1, options={"disturbance": {"kind": "jump", "step": 42, "dx": 0.04,
                                               "dy": -0.04}})
    hold_steps(env, 10)
    for clone in (copy.deepcopy(env.unwrapped), pickle.loads(pickle.dumps(env.unwrapped))):
        a = [(s, "disturbance" in i) for s, i in hold_steps(clone, 40)]
        assert [t for t, (_, fired) in enumerate(a) if fired] == [32]
    # ... and a moving socket's track
    env = make_env(PEG_MOVING, obs_mode="state")
    env.reset(seed=1)
    hold_steps(env, 10)
    clone = pickle.loads(pickle.dumps(env.unwrapped))
    np.testing.assert_array_equal(np.stack([s for s, _ in hold_steps(clone, 20)]),
                                  np.stack([s for s, _ in hold_steps(env, 20)]))


# ------------------------------------------------------------------------ action noise

def noisy_ctrl(make_env, seed: int, steps: int = 30, **kwargs) -> np.ndarray:
    env = make_env(PICK, obs_mode="state", **kwargs)
    env.reset(seed=seed, options={"disturbance": None})
    command = env.unwrapped.hold_action()
    out = []
    for _ in range(steps):
        env.step(command)
        out.append(env.unwrapped.data.ctrl.copy())
        np.testing.assert_array_equal(env.unwrapped.hold_action(), command)  # noiseless
    return np.stack(out) - command


def test_action_noise_is_seeded_per_step_on_the_arm_joints(make_env):
    noise = noisy_ctrl(make_env, 4, action_noise=0.1)
    np.testing.assert_array_equal(noise, noisy_ctrl(make_env, 4, action_noise=0.1))
    assert not np.allclose(noise, noisy_ctrl(make_env, 5, action_noise=0.1))
    arms = noise[:, np.r_[0:7, 8:15]]
    assert np.all(noise[:, [7, 15]] == 0.0)  # not the grippers
    assert 0.07 < arms.std() < 0.13  # clipping at a joint limit trims a little
    assert np.all(noisy_ctrl(make_env, 4) == 0.0)


def test_the_noise_walk_integrates(make_env):
    walk = noisy_ctrl(make_env, 4, steps=200, action_noise_walk=0.01)
    early, late = walk[:20, np.r_[0:7, 8:15]].std(), walk[-20:, np.r_[0:7, 8:15]].std()
    assert late > 2.0 * early  # a random walk spreads as sqrt(t)
    steps = np.diff(walk[:, np.r_[0:7, 8:15]], axis=0)
    assert 0.007 < steps.std() < 0.013  # its increments are the draws


@pytest.mark.parametrize("kwargs", [{"action_noise": -0.1}, {"action_noise": 2.0},
                                    {"action_noise": 0.1, "action_noise_walk": 0.1}])
def test_bad_noise_settings_are_refused(make_env, kwargs):
    with pytest.raises(ValueError, match="action_noise"):
        make_env(PICK, obs_mode="state", **kwargs)


# ------------------------------------------------------------------- the replanning expert

@pytest.mark.parametrize("env_id", [*DYNAMIC, "RoboIMI-Transfer-v1", "RoboIMI-PegSocket-v1"])
def test_with_a_frozen_scene_replanning_changes_nothing(make_env, env_id):
    """The incremental update c_t = c_{t-1} + (s_t - s_{t-1}) / (1 - s_{t-1}) (g - c_{t-1})
    with a constant goal is start + s_t (g - start): fed one observation throughout, the
    replanning expert's every action is the phase-start expert's, to 1e-9 rad."""
    env = make_env(env_id, obs_mode="state")
    obs, _ = env.reset(seed=2001)
    frozen = make_expert_for(env_id), make_expert_for(env_id)
    frozen[0].replan, frozen[1].replan = True, False
    for expert in frozen:
        expert.reset()
    steps = sum(round(phase.duration * 50) for phase in frozen[0].phases) + 5
    for _ in range(steps):
        a, b = (expert.act(obs) for expert in frozen)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    # ... but replanning moves with a scene that moves: the box a few centimetres away
    moved = copy.deepcopy(obs)
    moved["env_state"] = moved["env_state"].copy()
    moved["env_state"][1] += 0.04
    for expert in frozen:
        expert.reset()
        for _ in range(10):
            expert.act(obs)
    a, b = (expert.act(moved) for expert in frozen)
    assert np.abs(a - b).max() > 1e-3


def play(env_id: str, seed: int, policy_kwargs: dict, timing: Timing | None = None,
         disturbance: object = "planned", max_steps: int | None = None):
    from reactvla_bench.suites import PlanSettings

    env = gym.make(env_id, obs_mode="state",
                   **({"max_episode_steps": max_steps} if max_steps else {}))
    try:
        episode = suite_for(env_id).plan(PlanSettings(env_id=env_id, episodes=1,
                                                      seed=seed))[0]
        options = episode.reset_options if disturbance == "planned" \
            else {"disturbance": disturbance}
        return run_episode(env, make_policy("scripted", **policy_kwargs), env_id, seed,
                           timing or Timing(), reset_options=options)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", DYNAMIC)
@pytest.mark.parametrize("seed", CALIBRATION_SEEDS)
def test_the_replanning_expert_succeeds_at_zero_delay(env_id, seed):
    outcome = play(env_id, seed, {"replan": True})
    assert outcome.error == ""
    assert outcome.success, f"{env_id} seed {seed}: max reward {outcome.max_reward}"


def test_the_peg_stays_in_the_moving_socket():
    """Past its script the peg-moving expert keeps following the socket: the peg stays on
    the pin to the end of the episode (every step of the last 80 scores 3)."""
    rewards = []

    class Rewards:
        def on_reset(self, obs, info):
            pass

        def on_infer(self, step, latency_s):
            pass

        def on_step(self, step, obs, action, reward, info):
            rewards.append(reward)

        def close(self):
            pass

    env = gym.make(PEG_MOVING, obs_mode="state")
    try:
        outcome = run_episode(env, make_policy("scripted"), PEG_MOVING, 2001, Timing(),
                              Rewards())
    finally:
        env.close()
    assert outcome.success and len(rewards) == 350
    assert rewards[-80:] == [3.0] * 80


JUMP_5CM = {"kind": "jump", "step": 45, "dx": 0.0, "dy": 0.05}


def test_planning_once_misses_a_box_that_jumped():
    """The plan-once contrast (one chunk of the whole episode from the reset observation,
    sync) lifts the box when it stays put, and misses it when it jumps 5 cm across the jaws;
    the replanning expert catches it."""
    once = {"replan": True, "chunk": 250}
    assert play(PICK, 2000, once, disturbance=None).success
    assert not play(PICK, 2000, once, disturbance=JUMP_5CM).success
    assert play(PICK, 2000, {"replan": True}, disturbance=JUMP_5CM).success


def test_a_plan_from_one_observation_carries_what_it_holds():
    """Planning every step from the reset observation, the replanning expert predicts its
    hands at their commands and the box with the hand that holds it: undisturbed, the
    whole hand-over planned once succeeds."""
    assert play(TRANSFER_JUMP, 2001, {"replan": True, "chunk": 400}, disturbance=None).success


def test_a_late_chunk_reacts_late():
    """Under a delay the replanning expert sees the jump only at its next call, and its
    chunk arrives d steps later still: with async at 16 steps (s = 16, chunks of 32) it
    misses a box that jumped at step 55, which it catches without delay and at 4 steps."""
    late = {"kind": "jump", "step": 55, "dx": 0.0, "dy": 0.05}
    assert play(PICK, 2000, {"replan": True}, disturbance=late).success
    quick = play(PICK, 2000, {"replan": True, "chunk": 8},
                 Timing(executor="async:s=4", latency="steps:4"), disturbance=late)
    assert quick.success
    slow = play(PICK, 2000, {"replan": True, "chunk": 32},
                Timing(executor="async:s=16", latency="steps:16"), disturbance=late)
    assert slow.error == "" and not slow.success


def test_reaction_steps_on_a_hand_made_command_sequence(make_env):
    """The suite's reaction time: steps from the jump until the commanded tool-centre point
    has moved 20 % of the jump along it. Here it holds until step 45 + 4, slides 2 cm
    across the jump's direction (which does not count), then 4 mm a step along it from
    step 50: 8 mm at step 51, 12 mm (past 0.2 x 5 cm) at step 52, so 52 - 45 = 7."""
    from reactvla_bench.envs.roboimi.experts import down_rotation
    from reactvla_bench.envs.roboimi.kinematics import ArmKinematics

    env = make_env(PICK, obs_mode="state")
    env.reset(seed=0, options={"disturbance": None})
    arm = ArmKinematics(env.unwrapped.model, "right")
    home = env.unwrapped.hold_action()
    p0 = arm.forward(home[8:15].astype(float))[0] + [0.0, 0.0, -0.1]
    along, across = np.array([0.6, -0.8, 0.0]), np.array([0.8, 0.6, 0.0])
    commands, q = [], home[8:15].astype(float)
    for t in range(70):
        target = p0 + across * min(max(t - 45, 0), 4) * 0.005 \
            + along * max(t - 49, 0) * 0.004
        q = arm.solve(q, target, down_rotation("right"), iterations=200, tolerance=1e-9)
        command = home.copy()
        command[8:15] = q
        commands.append(command)
    jump = {"kind": "jump", "step": 45, "dx": 0.03, "dy": -0.04}
    suite = suite_for(PICK)
    assert suite.reaction_steps(env, jump, commands, 45) == 7
    assert suite.reaction_steps(env, {**jump, "dx": -0.03, "dy": 0.04}, commands, 45) is None
    roll = {"kind": "roll", "step": 45, "vy": 0.1, "y0": -0.1}  # 1 cm towards +y
    assert suite.reaction_steps(env, roll, commands, 45) == 4  # y: 0.6 x 2 cm at step 49
    track = {"kind": "track", "step": 0, "ay": 0.02, "period_y": 2.0, "phase_y": 0.0,
             "az": 0.02, "period_z": 2.0, "phase_z": 0.0}
    assert suite.reaction_steps(env, track, commands, 0) is None


@pytest.mark.parametrize("env_id", [PICK, "RoboIMI-PegSocket-v1"])
def test_the_batched_tool_chain_is_mujocos_forward_kinematics(make_env, env_id):
    """``ToolChain.positions`` (all steps at once, for the reaction time) against
    ``mj_kinematics`` through ``ArmKinematics.forward``, for both arms at random joint
    angles within their limits: a turn about the wrong axis or in the wrong order fails it
    by centimetres."""
    from reactvla_bench.envs.roboimi.kinematics import ArmKinematics

    env = make_env(env_id, obs_mode="state")
    env.reset(seed=0)
    rng = np.random.default_rng(5)
    for arm in ("left", "right"):
        reference = ArmKinematics(env.unwrapped.model, arm)
        q = rng.uniform(reference.lower, reference.upper, size=(12, 7))
        expected = np.array([reference.forward(row)[0] for row in q])
        np.testing.assert_allclose(env.unwrapped.tool_positions(arm, q), expected, atol=1e-9)


MADE_UP_ARM = """<mujoco><worldbody>
  <body name="right/base" pos="0.3 -0.1 0.2" quat="0.9 0.1 0.3 0.2">
    <body name="right/a" pos="0.05 0.02 0.1" quat="0.8 0 0.6 0"><geom size="0.01"/>
      <joint name="right/joint1" axis="0 0 1" pos="0.01 0.02 0"/>
      <joint name="right/joint2" axis="0 -1 0" pos="0 0.03 0.01" ref="0.4"/>
      <body name="right/b" pos="0 0 0.2"><geom size="0.01"/>
        <joint name="right/joint3" axis="1 1 0"/>
        <joint name="right/joint4" axis="-1 0 0" pos="0.02 0 0"/>
        <joint name="right/joint5" axis="0.3 0.5 0.8" ref="-0.3"/>
        <body name="right/c" pos="0.1 0.05 0.15" quat="0.7 0.7 0 0"><geom size="0.01"/>
          <joint name="right/joint6" axis="0 1 0" pos="0 0 0.05"/>
          <joint name="right/joint7" axis="0 0 -1"/>
          <site name="right/tcp" pos="0.02 0.03 0.12"/>
        </body></body></body></body>
</worldbody></mujoco>"""


def test_the_tool_chain_on_a_made_up_arm_with_what_roboimis_lack():
    """Rotated and offset bodies, hinges with anchors, several hinges in one body,
    negative and slanted axes, and refs (MuJoCo turns a hinge by q - ref): the batched
    chain against mj_kinematics to 1e-9."""
    import mujoco

    from reactvla_bench.envs.roboimi.kinematics import ARM_JOINTS, ToolChain

    model = mujoco.MjModel.from_xml_string(MADE_UP_ARM)
    data = mujoco.MjData(model)
    address = [model.jnt_qposadr[model.joint(f"right/{name}").id] for name in ARM_JOINTS]
    q = np.random.default_rng(3).uniform(-2.0, 2.0, size=(9, 7))
    expected = []
    for row in q:
        data.qpos[address] = row
        mujoco.mj_kinematics(model, data)
        expected.append(data.site_xpos[model.site("right/tcp").id].copy())
    np.testing.assert_allclose(ToolChain(model, "right").positions(q), expected, atol=1e-9)


def test_the_reaction_waits_for_the_delay():
    """Through the harness: a chunk cannot turn before it arrives, so the reaction at a
    delay of 8 steps is at least 8, and later than at none; plan-once never reacts."""
    quick = play(PICK, 2003, {"replan": True})
    slow = play(PICK, 2003, {"replan": True, "chunk": 16},
                Timing(executor="async:s=8", latency="steps:8"))
    once = play(PICK, 2003, {"replan": True, "chunk": 250})
    assert quick.disturbance_step == slow.disturbance_step == once.disturbance_step
    assert quick.reaction_steps is not None and slow.reaction_steps >= 8
    assert slow.reaction_steps > quick.reaction_steps and once.reaction_steps is None
    assert quick.reacted and slow.reacted and once.reacted is False  # measured: "never"


def test_an_episode_cut_short_after_the_jump_has_an_unknown_reaction():
    """Plan-once never turns to the jump: "never" (reacted 0) over a whole episode, but
    unknown (None) where a fault ends the episode after the jump, before its end."""
    from reactvla_bench.policies.simple.policies import ScriptedPolicy

    class Failing(ScriptedPolicy):
        def infer(self, obs):
            self.calls = getattr(self, "calls", 0) + 1
            if self.calls > 1:
                raise RuntimeError("gone")
            return super().infer(obs)

    jump = {"kind": "jump", "step": 45, "dx": 0.0, "dy": 0.05}
    env = gym.make(PICK, obs_mode="state")
    try:
        whole = run_episode(env, make_policy("scripted", replan=True, chunk=250), PICK, 0,
                            Timing(), reset_options={"disturbance": jump})
        cut = run_episode(env, Failing(replan=True, chunk=60), PICK, 0, Timing(),
                          reset_options={"disturbance": jump})
    finally:
        env.close()
    assert whole.reacted is False and whole.error == ""
    assert "gone" in cut.error and cut.disturbance_step == 45 and cut.reacted is None


def test_the_scripted_policy_refuses_a_bad_replan():
    with pytest.raises(ValueError, match="replan must be True or False"):
        make_policy("scripted", replan="yes")


# ---------------------------------------------------------------------- the suite's view

@pytest.mark.parametrize("env_id", DYNAMIC)
def test_every_dynamic_id_has_an_expert_a_table_and_a_horizon(env_id):
    suite = suite_for(env_id)
    expert = suite.expert(env_id)
    assert expert.replan  # the dynamic tasks' experts replan by default
    table = layouts()["roboimi-dynamic"]
    assert env_id in table.env_ids() and table.metric == "success"
    assert gym.spec(env_id).max_episode_steps == {PICK: 250, CATCH: 250, TRANSFER_JUMP: 400,
                                                  PEG_MOVING: 350}[env_id]
    assert suite.max_step_reward(env_id) == {PICK: 2.0, CATCH: 2.0, TRANSFER_JUMP: 4.0,
                                             PEG_MOVING: 3.0}[env_id]
    assert suite.disturbances(env_id)
