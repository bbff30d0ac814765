"""Forward and inverse kinematics of one RoboIMI arm, on MuJoCo's own Jacobians.

The scripted experts plan in Cartesian space (tool-centre-point poses) and drive the
joint-space environment, so they need IK. We solve it with damped least squares on
``mj_jacSite`` plus a null-space pull towards a preferred posture, which keeps the redundant
7-DoF arm on one elbow-up branch (Buss, "Introduction to Inverse Kinematics with Jacobian
Transpose, Pseudoinverse and Damped Least Squares methods", 2004, section 5).
A private ``MjData`` is used, so solving never disturbs a running simulation.
"""

from __future__ import annotations

import mujoco
import numpy as np

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))


def orientation_error(current: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) taking the ``current`` rotation matrix to ``target`` (world frame)."""
    quat_current = np.empty(4)
    quat_target = np.empty(4)
    mujoco.mju_mat2Quat(quat_current, current.reshape(9))
    mujoco.mju_mat2Quat(quat_target, target.reshape(9))
    error_local = np.empty(3)
    # mju_subQuat gives the rotation in the frame of `current`; rotate it into the world frame.
    mujoco.mju_subQuat(error_local, quat_target, quat_current)
    return current @ error_local


class ToolChain:
    """Forward kinematics of one arm's tool-centre point for many joint vectors at once.

    The reaction time (``suite.RoboIMISuite.reaction_steps``) reads the commanded tool
    position of every step after a disturbance; one ``mj_kinematics`` per step costs more
    than the harness may spend. This composes, in NumPy and for all steps together, the same
    chain ``mj_kinematics`` walks body by body (MuJoCo documentation, "Computation": a body's
    frame is its parent's moved by the body's fixed offset, then turned by each hinge about
    its axis through its anchor): from the world to the arm's ``tcp`` site, through the
    arm's seven hinges and nothing else. Everything between two hinges is fixed, so it is
    folded at construction into one affine map (a rotation and an offset, the hinges'
    anchors included); a point is then carried from the tip up by the seven turns and the
    maps between them. ``tests/test_roboimi_dynamic.py`` holds it to ``mj_kinematics``, on
    RoboIMI's arms and on a made-up chain with what they lack.
    """

    def __init__(self, model: mujoco.MjModel, arm: str):
        columns = {model.joint(f"{arm}/{name}").id: i for i, name in enumerate(ARM_JOINTS)}
        site = model.site(f"{arm}/tcp")
        refs = np.zeros(len(ARM_JOINTS))
        # the chain from the tip up: ("map", R, t) for p -> R p + t, ("turn", hinge)
        chain: list[tuple] = [("map", np.eye(3), model.site_pos[site.id].copy())]
        body = int(model.site_bodyid[site.id])
        while body != 0:
            first = model.body_jntadr[body]
            for joint in reversed(range(first, first + model.body_jntnum[body])):
                if model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_HINGE or joint not in columns:
                    raise ValueError(f"{model.joint(joint).name}: the chain to {arm}/tcp moves "
                                     f"only through the arm's hinges {ARM_JOINTS}")
                anchor, axis = model.jnt_pos[joint].copy(), model.jnt_axis[joint].copy()
                # about its anchor: to the anchor's frame, turn, and back
                chain += [("map", np.eye(3), -anchor), ("turn", columns[joint], axis),
                          ("map", np.eye(3), anchor)]
                # MuJoCo turns a hinge by qpos - qpos0 (its ref)
                refs[columns[joint]] = model.qpos0[model.jnt_qposadr[joint]]
            rotation = np.empty(9)
            mujoco.mju_quat2Mat(rotation, model.body_quat[body])
            chain.append(("map", rotation.reshape(3, 3), model.body_pos[body].copy()))
            body = int(model.body_parentid[body])
        self.refs = refs
        # consecutive maps folded: (R2, t2) after (R1, t1) is (R2 R1, R2 t1 + t2)
        self.start: np.ndarray | None = None  # the tip before the first turn (3,)
        self.steps: list[tuple] = []  # ("turn", column, plane or axis), ("map", R|None, t)
        rotation, offset = np.eye(3), np.zeros(3)
        for entry in chain + [("turn", None, None)]:
            if entry[0] == "map":
                rotation, offset = entry[1] @ rotation, entry[1] @ offset + entry[2]
                continue
            if self.start is None:
                self.start = offset  # the site's point, fixed
            else:
                self.steps += _fixed_map(rotation, offset)
            if entry[1] is not None:
                axis = entry[2]
                self.steps.append(("turn", entry[1], _coordinate_plane(axis) or axis))
            rotation, offset = np.eye(3), np.zeros(3)

    def positions(self, q: np.ndarray) -> np.ndarray:
        """Tool-centre-point positions (N, 3) at the joint angles ``q`` (N, 7). The points
        are one (3, N) array carried from the tip up: a hinge about a coordinate axis (all
        of RoboIMI's) turns the two coordinates of its plane, any other turns by
        Rodrigues' formula, v cos(a) + (k x v) sin(a) + k (k . v) (1 - cos(a)); a fixed map
        that moves along one coordinate adds to that row alone, the identity is skipped
        (``_fixed_map``)."""
        q = np.asarray(q, dtype=float).reshape(-1, len(ARM_JOINTS)) - self.refs
        cos, sin = np.cos(q).T, np.sin(q).T  # (7, N)
        point = np.repeat(self.start[:, None], len(q), axis=1)
        for kind, a, b in self.steps:  # in place where it can: few and small arrays
            if kind == "shift":
                point[a] += b
            elif kind == "map":
                point = point + b[:, None] if a is None else a @ point + b[:, None]
            elif isinstance(b, tuple):
                i, j, sign = b
                c, s = cos[a], (sin[a] if sign > 0 else -sin[a])
                pi, pj = point[i], point[j]  # views: row j turns in place after row i's new
                turned = pi * c
                turned -= pj * s
                pj *= c
                pj += pi * s
                point[i] = turned
            else:
                c, s = cos[a], sin[a]
                cross = np.array([[0.0, -b[2], b[1]], [b[2], 0.0, -b[0]], [-b[1], b[0], 0.0]])
                point = point * c + (cross @ point) * s + np.outer(b, (b @ point) * (1.0 - c))
        return point.T


def _fixed_map(rotation: np.ndarray, offset: np.ndarray) -> list[tuple]:
    """The steps of the fixed map p -> R p + t between two hinges: none for the identity,
    ("shift", coordinate, t_k) for a move along one coordinate, else ("map", R or None, t)."""
    if not np.allclose(rotation, np.eye(3), rtol=0, atol=1e-15):
        return [("map", rotation, offset)]
    moved = np.flatnonzero(offset)
    if len(moved) == 0:
        return []
    if len(moved) == 1:
        return [("shift", int(moved[0]), float(offset[moved[0]]))]
    return [("map", None, offset)]


def _coordinate_plane(axis: np.ndarray) -> tuple[int, int, float] | None:
    """For a unit axis along a coordinate (+-x, +-y or +-z): the two coordinates (i, j) it
    turns, in the right-handed order, and its sign; None for any other axis."""
    k = np.flatnonzero(axis)
    if len(k) != 1 or abs(axis[k[0]]) != 1.0:
        return None
    k = int(k[0])
    return (k + 1) % 3, (k + 2) % 3, float(np.sign(axis[k]))


class ArmKinematics:
    """FK/IK of the arm named ``arm`` ("left" or "right") of a RoboIMI model."""

    def __init__(self, model: mujoco.MjModel, arm: str, damping: float = 1e-2):
        self.model = model
        self.data = mujoco.MjData(model)
        joint_ids = [model.joint(f"{arm}/{name}").id for name in ARM_JOINTS]
        self.qpos_adr = np.array([model.jnt_qposadr[j] for j in joint_ids])
        self.dof_adr = np.array([model.jnt_dofadr[j] for j in joint_ids])
        self.lower = model.jnt_range[joint_ids, 0].copy()
        self.upper = model.jnt_range[joint_ids, 1].copy()
        self.site_id = model.site(f"{arm}/tcp").id
        self.damping = damping
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool-centre-point position (3,) and rotation matrix (3, 3) at joint angles ``q`` (7,)."""
        self.data.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(self.model, self.data)
        return (
            self.data.site_xpos[self.site_id].copy(),
            self.data.site_xmat[self.site_id].reshape(3, 3).copy(),
        )

    def solve(
        self,
        q_init: np.ndarray,
        target_pos: np.ndarray,
        target_rot: np.ndarray,
        posture: np.ndarray | None = None,
        iterations: int = 30,
        tolerance: float = 1e-5,
        posture_gain: float = 0.05,
        max_step: float = 0.2,
    ) -> np.ndarray:
        """Joint angles (7,) that put the tool centre point at ``target_pos`` with ``target_rot``.

        Starts from ``q_init`` (warm start: the previous solution along a trajectory) and stops
        when the pose error norm falls below ``tolerance`` (metres plus radians). The result is
        within the joint limits; an unreachable target returns the closest pose found.
        """
        q = np.array(q_init, dtype=float)
        for _ in range(iterations):
            pos, rot = self.forward(q)
            error = np.concatenate([target_pos - pos, orientation_error(rot, target_rot)])  # (6,)
            if np.linalg.norm(error) < tolerance:
                break
            mujoco.mj_comPos(self.model, self.data)
            mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self.site_id)
            jac = np.vstack([self._jacp[:, self.dof_adr], self._jacr[:, self.dof_adr]])  # (6, 7)
            jjt = jac @ jac.T + (self.damping**2) * np.eye(6)
            pinv = jac.T @ np.linalg.solve(jjt, np.eye(6))  # (7, 6)
            step = pinv @ error
            if posture is not None:
                null = np.eye(7) - pinv @ jac
                step += null @ (posture_gain * (posture - q))
            norm = np.linalg.norm(step)
            if norm > max_step:
                step *= max_step / norm
            q = np.clip(q + step, self.lower, self.upper)
        return q
