"""The MuJoCo arena and its physics clock, the peer of `app.backends.sim.world.SimWorld`.

`MjWorld(settings)` builds the model (`app.backends.mj.model`) from the settings and their seed
and owns the clock: `step(n)` advances it, `t` reads it. Its state is kept current after every
step (positions, contacts), so that ground truth and contacts read between steps are the
world's now. Ground truth (`block_poses`) is for the referee and perception statistics only.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from app.backends.mj import model as mjmodel
from app.backends.mj import params as P
from app.backends.sim import layout
from app.backends.sim.realism import WorldRealism
from motion import kinematics, panda
from settings.model import Settings
from states.robot import BackendError

SETTLE_S = 0.2  # [s] physics after building, before the start signal (world.py's)
FRAME_ATOL = 1e-4  # [m] the URDF's link frames vs motion.kinematics at start-up
FRAME_RTOL = 1e-4  # [1] rotation matrix entries, same check


@dataclass(frozen=True)
class BlockBody:
    block: int
    name: str
    kind: str
    body: int  # object id (world.names)
    mj_body: int  # MuJoCo body id
    qpos: int  # address of its free joint's 7 coordinates


@dataclass(frozen=True)
class Arm:
    """Where one team's Panda lives in the model."""

    qpos: np.ndarray  # (7,) addresses of the arm joints
    qvel: np.ndarray  # (7,)
    act: np.ndarray  # (7,) actuator ids
    finger_qpos: np.ndarray  # (2,)
    finger_qvel: np.ndarray  # (2,)
    finger_act: np.ndarray  # (2,)
    bodies: dict[int, int]  # PyBullet link index -> MuJoCo body id
    ff: np.ndarray  # (7,) [s] kv / kp: ctrl = q + ff dq feeds the velocity forward


class MjWorld:
    """The arena in one MuJoCo model (headless)."""

    def __init__(self, settings: Settings, *, opponent: bool = True, opponent_plays: bool = False):
        """Build the arena; `opponent` adds the other team's Panda, standing still at its
        neutral pose unless `opponent_plays` (then it is driven like ours, head to head)."""
        self.settings = settings
        self.opponent_plays = opponent and opponent_plays
        self.arena = settings.arena
        self.realism = WorldRealism.draw(settings)
        self.model, self.index = mjmodel.build(settings, self.realism, opponent)
        self.data = mujoco.MjData(self.model)
        self.dt = float(self.model.opt.timestep)  # [s]
        self.steps = 0
        self.on_step: list = []  # callables run after every physics step (observers)
        self.turntable_held = False
        self.gui = False
        ix = self.index
        self.names = dict(ix.names)
        self.table = ix.table
        self.static_platform = dict(ix.static_platform)
        self.goal_platform = dict(ix.goal_platform)
        self.goal_top = {t: self.arena.platform_height + self.realism.surface_dz[
            f"{t}_goal_platform"] for t in layout.TEAMS}
        self.turntable = ix.turntable
        self.robots = dict(ix.robots)
        m = self.model
        self._turntable_act = m.actuator("turntable").id
        self._turntable_dof = m.jnt_dofadr[m.joint("turntable").id]
        self._turntable_qpos = m.jnt_qposadr[m.joint("turntable").id]
        self.arms = {team: self._arm(team) for team in self.robots}
        self.blocks: dict[str, BlockBody] = {}
        for spec in layout.arena_blocks(self.arena, settings.seed):
            j = m.joint(spec.name).id
            self.blocks[spec.name] = BlockBody(spec.block, spec.name, spec.kind,
                                               ix.blocks[spec.name], m.body(spec.name).id,
                                               int(m.jnt_qposadr[j]))
        self._block_of_object = {b.body: b for b in self.blocks.values()}
        d = self.data
        for team, arm in self.arms.items():
            d.qpos[arm.qpos] = panda.Q_NEUTRAL
            d.qpos[arm.finger_qpos] = mjmodel.neutral_fingers()
            self.command_arm(team, panda.Q_NEUTRAL, np.zeros(7))
            d.ctrl[arm.finger_act] = mjmodel.neutral_fingers()
        d.ctrl[self._turntable_act] = self.realism.turntable_target(0.0)
        mujoco.mj_forward(m, d)
        self._geom_object = ix.body_object[m.geom_bodyid]
        self._geom_link = ix.body_link[m.geom_bodyid]
        self.check_kinematics(settings.team)
        self.step(int(round(SETTLE_S / self.dt)))
        self.steps = 0  # the match clock starts after set-up

    def _arm(self, team: str) -> Arm:
        m = self.model
        joints = [m.joint(f"{team}/{n}").id for n in mjmodel.ARM_JOINTS]
        fingers = [m.joint(f"{team}/{n}").id for n in mjmodel.FINGER_JOINTS]
        act = np.array([m.actuator(f"{team}/{n}").id for n in mjmodel.ARM_JOINTS])
        bodies = {link: m.body(f"{team}/{name}").id for name, link in mjmodel.URDF_LINKS.items()}
        return Arm(
            qpos=m.jnt_qposadr[joints].copy(), qvel=m.jnt_dofadr[joints].copy(), act=act,
            finger_qpos=m.jnt_qposadr[fingers].copy(), finger_qvel=m.jnt_dofadr[fingers].copy(),
            finger_act=np.array([m.actuator(f"{team}/{n}").id for n in mjmodel.FINGER_JOINTS]),
            bodies=bodies, ff=np.array(P.ARM_KV) / np.array(P.ARM_KP),
        )

    # -- commands ---------------------------------------------------------------------------

    def command_arm(self, team: str, q: np.ndarray, dq: np.ndarray) -> None:
        """Position targets with velocity feed-forward for one arm (true joint terms)."""
        arm = self.arms[team]
        self.data.ctrl[arm.act] = np.asarray(q) + arm.ff * np.asarray(dq)

    def command_fingers(self, team: str, target: float, force: float) -> None:
        """Each finger's position target [m] and force limit [N]."""
        arm = self.arms[team]
        self.data.ctrl[arm.finger_act] = target
        self.model.actuator_forcerange[arm.finger_act] = (-force, force)

    # -- clock ------------------------------------------------------------------------------

    @property
    def t(self) -> float:
        """[s] physics time since the end of set-up."""
        return self.steps * self.dt

    def step(self, n: int = 1) -> None:
        """Advance physics by n steps; positions and contacts are current after each."""
        m, d = self.model, self.data
        wobble = self.realism.wobble is not None and not self.turntable_held
        for _ in range(n):
            if wobble:
                d.ctrl[self._turntable_act] = self.realism.turntable_target(self.t)
            mujoco.mj_step2(m, d)  # actuation, constraints, integration from the current state
            mujoco.mj_step1(m, d)  # the new state's kinematics and contacts
            self.steps += 1
            for f in self.on_step:
                f()

    def hold_turntable(self, held: bool, torque: float = 200.0) -> None:
        """Hold the turntable still with up to `torque` [N m], or hand it back to its motor."""
        self.turntable_held = held
        a = self._turntable_act
        force = torque if held else self.realism.turntable_force
        self.model.actuator_forcerange[a] = (-force, force)
        self.data.ctrl[a] = 0.0 if held else self.realism.turntable_target(self.t)

    def close(self) -> None:
        pass  # nothing outside the process (the renderers close their own contexts)

    def __enter__(self) -> "MjWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- state ------------------------------------------------------------------------------

    def arm_state(self, team: str) -> tuple[np.ndarray, np.ndarray]:
        """(q (7,) [rad], dq (7,) [rad/s]): the true joint angles and velocities."""
        arm = self.arms[team]
        return self.data.qpos[arm.qpos].copy(), self.data.qvel[arm.qvel].copy()

    def finger_states(self, team: str) -> list[tuple[float, float, None, float]]:
        """Per finger (position [m], velocity [m/s], None, applied force [N]): PyBullet's
        getJointStates layout, which `app.backends.sim.robot.fingers_done` reads."""
        arm, d = self.arms[team], self.data
        return [(float(d.qpos[q]), float(d.qvel[v]), None, float(d.actuator_force[a]))
                for q, v, a in zip(arm.finger_qpos, arm.finger_qvel, arm.finger_act)]

    def link_pose(self, team: str, link: int) -> np.ndarray:
        """(4, 4) a robot link's frame in the world (PyBullet's link index)."""
        b = self.arms[team].bodies[link]
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[b].reshape(3, 3)
        T[:3, 3] = self.data.xpos[b]
        return T

    def body_velocity(self, mj_body: int) -> tuple[np.ndarray, np.ndarray]:
        """(v (3,) [m/s] of the body's frame origin, w (3,) [rad/s]), world frame."""
        out = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_XBODY, mj_body, out, 0)
        return out[3:].copy(), out[:3].copy()

    def check_kinematics(self, team: str) -> None:
        """Raise BackendError unless the URDF's frames match motion.kinematics now."""
        q, _ = self.arm_state(team)
        ours = kinematics.link_frames(q)
        T_base_world = np.linalg.inv(layout.T_world_base(self.arena, team))
        T_hand_tcp = np.eye(4)
        T_hand_tcp[2, 3] = panda.TCP_D
        # PyBullet's links 0-6 are panda_link1-7, 7 the flange, 8 the hand
        checks = [(i, ours[i]) for i in range(8)] + [(8, ours[8] @ np.linalg.inv(T_hand_tcp))]
        for link_index, T_ours in checks:
            T = T_base_world @ self.link_pose(team, link_index)
            if not (np.allclose(T[:3, 3], T_ours[:3, 3], atol=FRAME_ATOL)
                    and np.allclose(T[:3, :3], T_ours[:3, :3], atol=FRAME_RTOL)):
                raise BackendError(
                    f"URDF link {link_index} frame disagrees with motion.kinematics at "
                    f"q={list(q)}:\nURDF\n{T}\nkinematics\n{T_ours}")

    # -- ground truth -----------------------------------------------------------------------

    def block_pose(self, name: str) -> np.ndarray:
        b = self.blocks[name]
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[b.mj_body].reshape(3, 3)
        T[:3, 3] = self.data.xpos[b.mj_body]
        return T

    def block_poses(self) -> dict[str, np.ndarray]:
        """name -> T_world_block (4, 4), ground truth."""
        return {name: self.block_pose(name) for name in self.blocks}

    def block_poses_local(self, team: str) -> dict[str, np.ndarray]:
        """name -> T_base_block in `team`'s robot base frame, ground truth."""
        T_base_world = np.linalg.inv(layout.T_world_base(self.arena, team))
        return {n: T_base_world @ T for n, T in self.block_poses().items()}

    def place_block(self, name: str, T_world_block: np.ndarray) -> None:
        """Teleport a block at rest (test and set-up use only)."""
        b = self.blocks[name]
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.asarray(T_world_block[:3, :3], float).reshape(-1))
        self.data.qpos[b.qpos:b.qpos + 3] = T_world_block[:3, 3]
        self.data.qpos[b.qpos + 3:b.qpos + 7] = quat
        dof = self.model.jnt_dofadr[self.model.body_jntadr[b.mj_body]]
        self.data.qvel[dof:dof + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def set_arm(self, team: str, q: np.ndarray) -> None:
        """Put a team's arm at q and hold it there (test set-up only, never in a match)."""
        arm = self.arms[team]
        self.data.qpos[arm.qpos] = q
        self.data.qvel[arm.qvel] = 0.0
        self.command_arm(team, q, np.zeros(7))
        mujoco.mj_forward(self.model, self.data)

    def turntable_angle(self) -> float:
        """[rad] the disk's joint angle."""
        return float(self.data.qpos[self._turntable_qpos])

    def turntable_speed(self) -> float:
        """[rad/s] the disk's angular velocity."""
        return float(self.data.qvel[self._turntable_dof])

    # -- contacts, in PyBullet's terms ------------------------------------------------------

    def contact_pairs(self) -> np.ndarray:
        """(N, 4) int: (object a, link a, object b, link b) of every contact now."""
        d = self.data
        n = d.ncon
        if n == 0:
            return np.zeros((0, 4), dtype=np.int64)
        g = d.contact.geom[:n]
        return np.stack([self._geom_object[g[:, 0]], self._geom_link[g[:, 0]],
                         self._geom_object[g[:, 1]], self._geom_link[g[:, 1]]], axis=1)

    def contacts_of(self, obj: int) -> list[tuple]:
        """Contacts of object `obj` as PyBullet's getContactPoints(bodyA=obj) gives the fields
        the rules read: (flag, obj, other, link of obj, link of other)."""
        out = []
        for a, la, b, lb in self.contact_pairs().tolist():
            if a == obj:
                out.append((0, a, b, la, lb))
            elif b == obj:
                out.append((0, b, a, lb, la))
        return out
