"""The RoboIMI Gymnasium environment: a dual-arm MuJoCo platform with contact rewards."""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle

from ..schema import OBS_MODES, check_obs_mode
from .catch import CatchTask
from .contacts import ContactPairs
from .jump import PickJumpTask, TransferJumpTask
from .kinematics import ARM_JOINTS, ToolChain
from .peg_moving import PegMovingTask
from .peg_socket import PegSocketTask
from .rendering import CameraRenderer
from .task import VERSIONS, Task
from .transfer import TransferTask

TASKS: dict[str, type[Task]] = {
    "peg_socket": PegSocketTask, "transfer": TransferTask,
    # the dynamic tasks (issue 31): v1 rules, a seeded disturbance each
    "pick_jump": PickJumpTask, "catch": CatchTask, "transfer_jump": TransferJumpTask,
    "peg_moving": PegMovingTask,
}
CAMERAS = ("top", "left_wrist", "right_wrist")
ARMS = ("left", "right")

CONTROL_HZ = 50.0  # the task issue: 50 Hz control over a 2 ms physics step
_INSTABILITY_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)
SUCCESS_HOLD_S = 0.5  # the top reward must hold this long without interruption
# The action noise of an episode is drawn from np.random.default_rng([seed, NOISE_SALT]), one
# draw of 14 values per control step: the same on the same seed for every executor and
# latency, as Kinetix's (Physical-Intelligence/real-time-chunking-kinetix,
# src/train_expert.py, NoisyActionWrapper, ACTION_NOISE_STD = 0.1).
NOISE_SALT = 31_0002
_ARM_ACTIONS = np.r_[0:7, 8:15]  # the 14 arm joint targets of the action (not the grippers)


# Everything mj_step reads: time, qpos, qvel, act, warm start, controls, applied forces,
# mocap poses, equality activations (MuJoCo's mjSTATE_INTEGRATION).
_FULL_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


class RoboIMIEnv(gym.Env, EzPickle):
    """Dual-arm RoboIMI manipulation.

    ## Description
    Two 7-DoF arms with parallel-jaw grippers face each other across a table (left arm at
    x = -0.7 m, right arm at x = +0.7 m). ``task="peg_socket"``: the right arm picks the
    red peg, the left arm lifts the blue socket, and the peg goes into the socket until it
    touches the pin inside. ``task="transfer"``: the right arm lifts the red box and hands it
    to the left arm. Physics steps at 2 ms; the policy acts at 50 Hz (10 physics steps).

    ## Action Space
    ``Box(16,)`` float32, absolute position targets, left arm first:

    | index | meaning | unit | range |
    |---|---|---|---|
    | 0-6 | left arm joints 1-7 | rad | the joint ranges of the MJCF |
    | 7 | left gripper opening | - | [0, 1], 1 = open (8 cm) |
    | 8-14 | right arm joints 1-7 | rad | as above |
    | 15 | right gripper opening | - | [0, 1] |

    Actions are clipped to the range. A wrong shape or a non-finite value raises ValueError.

    ## Observation Space
    A dict. ``state``: float32 (16,), the measured joint angles and gripper openings in the
    action layout. ``images``: dict of uint8 (H, W, 3) frames from ``top``, ``left_wrist``
    and ``right_wrist`` (``obs_mode`` "pixels" or "all"). ``env_state``: float32 (7 n,),
    position and (w, x, y, z) quaternion of each object (``obs_mode`` "state" or "all";
    Peg-in-Socket: red_peg then blue_socket; Transfer: red_box).

    ## Rewards
    Computed from ``data.contact`` geom pairs matched in either order, once per control step.
    Peg-in-Socket: additive, at most 5 (see ``PegSocketTask``). Transfer: staged, at most 4
    (see ``TransferTask``). ``info["reward_terms"]`` holds the terms (or the stage).

    ## Success
    ``info["is_success"]`` turns True once the maximum reward has held for 0.5 s
    (25 control steps) without interruption, and stays True for the episode.

    ## Starting State
    Arms at the ``home`` keyframe, grippers open. Objects lie on the table, long axis along x
    (v1: turned by a yaw drawn uniformly from +-15 degrees, after the centre), centres drawn
    uniformly from the task's ``placements`` (Peg-in-Socket: peg x in
    [0.15, 0.30], socket x in [-0.30, -0.15]; Transfer: box x in [0.15, 0.30]; y in
    [-0.12, 0.12] for all), only from ``reset(seed=...)``'s generator.

    ## Episode End
    Truncation at the time limit (``max_episode_steps``, 1000 steps = 20 s by default; the
    dynamic tasks' own below); reaching success does not end the episode. Termination only
    if the physics diverges, with ``info["physics_error"]`` naming the problem.

    ## Dynamic tasks and disturbances
    Four tasks (v1 rules; issue 31) move something the policy must react to, by a seeded
    disturbance (its ranges are our choice, calibrated on seeds 2000..2049):

    * ``pick_jump`` (``RoboIMI-PickJump-v1``, horizon 250) and ``transfer_jump``
      (``RoboIMI-TransferJump-v1``, 400): ``jump``, at step k the box is shifted by
      (dx, dy), its velocity zeroed; k in [40, 60], ``|(dx, dy)|`` in [0.04, 0.07] m,
      ``|dy|`` in [0.035, 0.07] m (before the right arm's grasp).
    * ``catch`` (``RoboIMI-Catch-v1``, 250): ``roll``, the cylinder, at rest at y0, rolls
      along y at vy from step k towards the centre; k in [10, 40], ``|vy|`` in
      [0.05, 0.12] m/s, ``|y0|`` in [0.08, 0.15] m on the side it rolls from.
    * ``peg_moving`` (``RoboIMI-PegMoving-v1``, 350): ``track``, the kinematic socket moves
      along y and z sinusoids from step k = 0; amplitudes ``ay``, ``az`` in [0.015, 0.03] m,
      periods in [2, 4] s, phases in [0, 2 pi).

    ``PickJump`` and ``Catch`` are scored by the right arm alone (reward at most 2: grasped
    off the table, then grasped and airborne); ``TransferJump`` by Transfer's stages;
    ``PegMoving`` by the right arm's Peg-in-Socket terms (grasps the peg, peg airborne, peg
    on the pin: at most 3; the socket hangs at a centre drawn from x in [-0.14, -0.04],
    y in [-0.05, 0.05], z in [0.22, 0.28] m). A
    disturbance is a dict ``{"kind": ..., "step": k, ...}`` (``disturbances.py`` has the
    kinds). ``reset(options={"disturbance": d})`` plays ``d``; ``{"disturbance": None}``
    plays none; without the key a dynamic task draws its default from
    ``default_rng([seed, DISTURBANCE_SALT])``, the draw the suite plans with
    (``Suite.plan_disturbance``), so an episode is the same through the harness or alone.
    A disturbance fires at control step k (the (k+1)-th ``step``, from 0) before the
    physics; ``info["disturbance"]`` holds it on that step. One outside its ranges, of an
    unknown kind or on a static task is refused with a ValueError in one line.

    ## Action noise
    ``action_noise=sigma`` (rad) adds N(0, sigma^2) to each of the 14 arm joint targets at
    every control step (not to the grippers), then clips to the range; ``action_noise_walk=
    sigma`` adds an integrated random walk of such steps instead (its increments are the
    draws). Draws come from ``default_rng([seed, NOISE_SALT])``, one per step, so they pair
    across executors. Kinetix adds 0.1 to its actions, which are motor commands and
    integrate; here an action is an absolute joint target, the servos low-pass white noise
    on it and a walk drifts. Scales differ accordingly: on RoboIMI-PickJump-v1 (replanning
    expert, seeds 2000..2009) white noise of 0.01 rad keeps 10 of 10 successes, 0.03 rad 9,
    0.1 rad none (0.1 rad at the shoulder is 9 cm at the hand); a walk of 0.003 rad keeps
    8, of 0.01 rad 2.
    The hold action (``hold_action``) is the last command without its noise.

    ## Arguments
    ``task``, ``obs_mode`` ("pixels", "state", "all"), ``image_size`` (int or (H, W)),
    ``render_mode`` (None or "rgb_array"), ``render_camera`` ("angle", "front", "top", ...),
    ``render_size`` ((H, W) of ``render()``), ``render_quality`` ("fast": no shadows;
    "high": shadow-casting key light, about 20x slower on a CPU rasteriser), ``version``
    (0 or 1, the reward rules; see the Version History), ``action_noise`` and
    ``action_noise_walk`` (rad, default 0: none).

    ## Version History
    * The dynamic tasks (issue 31): ``RoboIMI-PickJump-v1``, ``RoboIMI-Catch-v1``,
      ``RoboIMI-TransferJump-v1``, ``RoboIMI-PegMoving-v1``, with v1's rules; ``action_noise``
      and ``action_noise_walk`` for every task. Without them the v0 and v1 ids play bit for
      bit as before.
    * v1: rewards that a resting or balanced object cannot earn. An object is airborne
      only while a gripper holds it (both finger pads) off the table and floor; every
      Peg-in-Socket gripper term is a grasp; Transfer's stage 3 needs a left finger, not
      the palm. Objects lie at a yaw drawn from +-15 degrees; the peg's radial clearance
      is 3 mm (v0: 5 mm; ManiSkill's PegInsertionSide-v1 clearance). ``version=1``; ids
      ``RoboIMI-PegSocket-v1``, ``RoboIMI-Transfer-v1``.
    * v0: initial release (kept unchanged: its scores stay comparable with themselves).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(CONTROL_HZ)}

    def __init__(
        self,
        task: str = "peg_socket",
        obs_mode: str = "pixels",
        image_size: int | tuple[int, int] = 256,
        render_mode: str | None = None,
        render_camera: str = "angle",
        render_size: tuple[int, int] = (480, 640),
        render_quality: str = "fast",
        version: int = 0,
        action_noise: float = 0.0,
        action_noise_walk: float = 0.0,
    ):
        EzPickle.__init__(
            self, task, obs_mode, image_size, render_mode, render_camera, render_size,
            render_quality, version, action_noise, action_noise_walk,
        )
        if task not in TASKS:
            raise ValueError(f"unknown RoboIMI task {task!r}; choose one of {sorted(TASKS)}")
        check_obs_mode(obs_mode)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        height, width = (image_size, image_size) if isinstance(image_size, int) else image_size
        if height <= 0 or width <= 0:
            raise ValueError(f"image_size must be positive, got {image_size!r}")

        if version not in VERSIONS:
            raise ValueError(f"RoboIMI has versions {list(VERSIONS)}, not {version!r}")
        for name, value in (("action_noise", action_noise),
                            ("action_noise_walk", action_noise_walk)):
            if isinstance(value, bool) or not isinstance(value, int | float) \
                    or not np.isfinite(value) or not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be a number in [0, 1] rad, got {value!r}")
        if action_noise and action_noise_walk:
            raise ValueError("give action_noise or action_noise_walk, not both")
        self.action_noise = float(action_noise)
        self.action_noise_walk = float(action_noise_walk)
        self._noisy = bool(action_noise or action_noise_walk)
        self.version = version
        self.model = mujoco.MjModel.from_xml_path(str(TASKS[task].xml_path(version)))
        self._tool_chains: dict[str, ToolChain] = {}  # by arm, for tool_positions
        self.data = mujoco.MjData(self.model)
        self.task = TASKS[task](self.model, version)
        self.instruction = self.task.instruction
        self.obs_mode = obs_mode
        self.render_mode = render_mode
        self.render_camera = render_camera
        self.control_hz = CONTROL_HZ
        self.frame_skip = round(1.0 / (CONTROL_HZ * self.model.opt.timestep))
        self.success_hold_steps = round(SUCCESS_HOLD_S * CONTROL_HZ)
        self._home = self.model.key("home").id
        self._renderer = CameraRenderer(self.model, render_quality)
        self._image_shape = (height, width)
        self._render_shape = tuple(render_size)
        for camera in (*CAMERAS, render_camera):
            self.model.camera(camera)  # raises KeyError naming an unknown camera

        self._joint_qpos_adr = np.array([
            self.model.jnt_qposadr[self.model.joint(f"{arm}/{joint}").id]
            for arm in ARMS for joint in ARM_JOINTS
        ])
        self._gripper_tendons = np.array([self.model.tendon(f"{arm}/gripper").id for arm in ARMS])

        low, high = self.model.actuator_ctrlrange.T.astype(np.float32)
        self.action_space = spaces.Box(low=low, high=high, dtype=np.float32)
        self.observation_space = self._make_observation_space()

        self._hold_steps = 0
        self._succeeded = False
        self._needs_reset = True  # stepping before the first reset is an error
        self._t = 0  # control steps since reset
        self.disturbance: dict | None = None  # this episode's, as reset found it
        self._disturb_at = -1  # the control step it fires at; -1: none
        self._kinematic = None  # moves the task's kinematic bodies at each physics step
        self._noise_rng: np.random.Generator | None = None
        self._walk = np.zeros(len(_ARM_ACTIONS))
        self._clean = self.model.key_ctrl[self._home].copy()  # the last command, noiseless

    # ----------------------------------------------------------------------------- copies

    def __getstate__(self):
        """The constructor's arguments (EzPickle) and the full simulation state: a pickled
        or deep-copied env resumes where the original was, not at time 0."""
        state = EzPickle.__getstate__(self)
        physics = np.empty(mujoco.mj_stateSize(self.model, _FULL_STATE))
        mujoco.mj_getState(self.model, self.data, physics, _FULL_STATE)
        state["_simulation"] = {
            "physics": physics, "hold_steps": self._hold_steps, "succeeded": self._succeeded,
            "needs_reset": self._needs_reset, "np_random": self._np_random,
            "t": self._t, "disturbance": copy.deepcopy(self.disturbance),
            "noise_rng": copy.deepcopy(self._noise_rng), "walk": self._walk.copy(),
            "clean": self._clean.copy(), "task": copy.deepcopy(self.task.extra_state()),
        }
        return state

    def __setstate__(self, state):
        simulation = state.pop("_simulation", None)
        EzPickle.__setstate__(self, state)
        if simulation is not None:
            mujoco.mj_setState(self.model, self.data, simulation["physics"], _FULL_STATE)
            mujoco.mj_forward(self.model, self.data)
            self._hold_steps = simulation["hold_steps"]
            self._succeeded = simulation["succeeded"]
            self._needs_reset = simulation["needs_reset"]
            self._np_random = simulation["np_random"]
            if "t" in simulation:  # pickled by a version with disturbances
                self.task.set_extra_state(simulation["task"])
                self._t = simulation["t"]
                self._set_disturbance(simulation["disturbance"])
                self._noise_rng = simulation["noise_rng"]
                self._walk = simulation["walk"]
                self._clean = simulation["clean"]

    # ----------------------------------------------------------------- spaces and observations

    def _make_observation_space(self) -> spaces.Dict:
        # Bounds: the control range widened by a margin for soft joint limits and contact
        # penetration; object positions within the 10 m around the table, unit quaternions.
        margin = np.tile([0.1] * 7 + [0.05], 2)
        fields: dict[str, spaces.Space] = {
            "state": spaces.Box((self.action_space.low - margin).astype(np.float32),
                                (self.action_space.high + margin).astype(np.float32),
                                dtype=np.float32)
        }
        if "images" in OBS_MODES[self.obs_mode]:
            image = spaces.Box(0, 255, shape=(*self._image_shape, 3), dtype=np.uint8)
            fields["images"] = spaces.Dict({camera: image for camera in CAMERAS})
        if "env_state" in OBS_MODES[self.obs_mode]:
            bound = np.tile([10.0] * 3 + [1.0] * 4, len(self.task.objects)).astype(np.float32)
            fields["env_state"] = spaces.Box(-bound, bound, dtype=np.float32)
        return spaces.Dict(fields)

    def robot_state(self) -> np.ndarray:
        """Measured joint angles and gripper openings, in the action layout, (16,)."""
        joints = self.data.qpos[self._joint_qpos_adr].reshape(2, 7)
        grippers = self.data.ten_length[self._gripper_tendons].reshape(2, 1)
        return np.concatenate([joints, grippers], axis=1).reshape(16).astype(np.float32)

    def object_poses(self) -> np.ndarray:
        """Position and quaternion of every task object, concatenated, (7 n,)."""
        poses = [self.task.object_pose(self.data, name) for name in self.task.objects]
        return np.concatenate(poses).astype(np.float32)

    def _observation(self) -> dict[str, Any]:
        obs: dict[str, Any] = {"state": self.robot_state()}
        if "images" in self.observation_space.spaces:
            obs["images"] = {
                camera: self._renderer.render(self.data, camera, self._image_shape)
                for camera in CAMERAS
            }
        if "env_state" in self.observation_space.spaces:
            obs["env_state"] = self.object_poses()
        return obs

    # ----------------------------------------------------------------------- gymnasium API

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._needs_reset = True  # until the reset is through (a refused disturbance)
        mujoco.mj_resetDataKeyframe(self.model, self.data, self._home)
        self.task.place_objects(self.data, self.np_random)
        if self.task.disturbances or (options and options.get("disturbance") is not None):
            self._set_disturbance(self._disturbance_of(options, seed))
            self.task.prepare(self.data, self.disturbance)
            if self._kinematic is not None:
                self._kinematic(self.data, 0.0)
        if self._noisy:
            noise_seed = seed if seed is not None else int(self.np_random.integers(2**63))
            self._noise_rng = np.random.default_rng([noise_seed, NOISE_SALT])
            self._walk = np.zeros(len(_ARM_ACTIONS))
            self._clean = self.model.key_ctrl[self._home].copy()
        mujoco.mj_forward(self.model, self.data)
        self._t = 0
        self._hold_steps = 0
        self._succeeded = False
        self._needs_reset = False
        info = {"instruction": self.instruction, "is_success": False}
        return self._observation(), info

    def _disturbance_of(self, options: dict | None, seed: int | None) -> dict | None:
        """The episode's disturbance: ``options["disturbance"]``, checked against the task's
        kinds; without the key, the task's default drawn from the seed."""
        kinds = self.task.disturbances
        if options is not None and "disturbance" in options:
            given = options["disturbance"]
            if given is None:
                return None
            if not kinds:
                raise ValueError(f"RoboIMI task {self.task.name!r} has no disturbances, got "
                                 f"{given!r}")
            kind = given.get("kind") if isinstance(given, dict) else None
            if kind not in kinds:
                raise ValueError(f"RoboIMI task {self.task.name!r} has the disturbances "
                                 f"{list(kinds)}, not {kind!r}")
            return copy.deepcopy(kinds[kind].check(given))
        default = next(iter(kinds.values()))
        if seed is None:  # an unseeded reset: a seed from the env's own generator
            seed = int(self.np_random.integers(2**63))
        return default.draw(seed)

    def _set_disturbance(self, disturbance: dict | None) -> None:
        self.disturbance = disturbance
        self._disturb_at = -1 if disturbance is None else int(disturbance["step"])
        self._kinematic = self.task.kinematic(disturbance)

    def tool_positions(self, arm: str, q: np.ndarray) -> np.ndarray:
        """The tool-centre-point positions (N, 3) of ``arm`` at its joint angles ``q`` (N, 7),
        all at once (``kinematics.ToolChain``, built on first use and kept)."""
        if arm not in self._tool_chains:
            self._tool_chains[arm] = ToolChain(self.model, arm)
        return self._tool_chains[arm].positions(q)

    def hold_action(self) -> np.ndarray:
        """The action that keeps the current commands: what the robot does while it waits
        (with action noise: the last command without its noise)."""
        if self._noisy:
            return self._clean.astype(np.float32)
        return self.data.ctrl.astype(np.float32)

    def _add_noise(self, command: np.ndarray) -> np.ndarray:
        """``command`` with this step's action noise on its arm joint targets, clipped."""
        self._clean = command
        draw = self._noise_rng.normal(size=len(_ARM_ACTIONS))
        noisy = command.copy()
        if self.action_noise_walk:
            self._walk += self.action_noise_walk * draw
            noisy[_ARM_ACTIONS] += self._walk
        else:
            noisy[_ARM_ACTIONS] += self.action_noise * draw
        return np.clip(noisy, self.action_space.low, self.action_space.high)

    def validate_action(self, action: Any) -> np.ndarray:
        """The action as float64 (16,), clipped to the control range; ValueError if malformed."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape}, got {action.shape}"
            )
        if not np.all(np.isfinite(action)):
            bad = np.flatnonzero(~np.isfinite(action)).tolist()
            raise ValueError(f"action has non-finite values at indices {bad}")
        return np.clip(action, self.action_space.low, self.action_space.high)

    def step(self, action):
        if self._needs_reset:
            raise gym.error.ResetNeeded("call reset() before step()")
        command = self.validate_action(action)
        self.data.ctrl[:] = self._add_noise(command) if self._noisy else command
        t = self._t
        self._t = t + 1
        fired = None
        if t == self._disturb_at:  # the one test per step that disturbances cost
            self.task.disturb(self.data, self.disturbance)
            mujoco.mj_forward(self.model, self.data)
            fired = copy.deepcopy(self.disturbance)
        warnings_before = self._instability_warnings()
        if self._kinematic is None:
            mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        else:  # a kinematic body moves at every physics step, to its pose at the step's end
            dt = self.model.opt.timestep
            for _ in range(self.frame_skip):
                self._kinematic(self.data, self.data.time + dt)
                mujoco.mj_step(self.model, self.data)
        diverged = self._instability_warnings() > warnings_before or not np.all(
            np.isfinite(self.data.qpos)
        )
        if diverged:
            # MuJoCo has reset the state; report the episode as ended rather than crash.
            mujoco.mj_resetDataKeyframe(self.model, self.data, self._home)
            mujoco.mj_forward(self.model, self.data)
            info = {
                "physics_error": "simulation diverged (NaN, Inf or huge accelerations)",
                "is_success": self._succeeded,
                "reward_terms": {},
            }
            if fired is not None:
                info["disturbance"] = fired
            return self._observation(), 0.0, True, False, info

        reward, terms = self.task.reward(ContactPairs.from_data(self.data), self.data)
        self._hold_steps = self._hold_steps + 1 if reward >= self.task.max_reward else 0
        self._succeeded |= self._hold_steps >= self.success_hold_steps
        info = {"reward_terms": terms, "is_success": self._succeeded}
        if fired is not None:
            info["disturbance"] = fired
        return self._observation(), reward, False, False, info

    def _instability_warnings(self) -> int:
        """How often MuJoCo has found NaN, Inf or huge values in qpos, qvel or qacc."""
        return sum(int(self.data.warning[kind].number) for kind in _INSTABILITY_WARNINGS)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self._renderer.render(self.data, self.render_camera, self._render_shape)

    def close(self):
        self._renderer.close()
