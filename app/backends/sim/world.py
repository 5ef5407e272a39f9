"""The simulated arena (DESIGN section 1): table, platforms, turntable, blocks and the Pandas.

`SimWorld(settings)` builds everything from the settings and their seed (the same seed gives
the same arena) and owns the physics clock: `step(n)` advances it, `t` reads it. Ground truth
(`block_poses`) is for the referee and perception statistics only, never for the controller.
"""

from __future__ import annotations

import functools
import math
import time as _time
from dataclasses import dataclass

import numpy as np
import pybullet as pb
import pybullet_data
from pybullet_utils.bullet_client import BulletClient

from app import tags
from states.robot import BackendError
from app.backends.sim import assets, camera, layout
from app.backends.sim.realism import WorldRealism
from app.backends.sim.quiet import c_output_silenced
from app.backends.sim.sleep import Settler
from motion import kinematics, panda
from settings.model import Settings

BLOCK_FRICTION = 0.8  # [1] lateral friction of blocks (NOTES: 0.5-1.0)
TURNTABLE_FRICTION = 1.0  # [1]
SURFACE_FRICTION = 0.8  # [1] table and platforms
TURNTABLE_DISK_THICKNESS = 0.02  # [m]
TURNTABLE_DISK_MASS = 5.0  # [kg]
TABLE_HALF = (1.2, 1.8, 0.02)  # [m] table half extents; its top is the world z = 0
SETTLE_S = 0.2  # [s] physics after building, before the start signal
FRAME_ATOL = 1e-4  # [m] URDF link frames vs motion.kinematics at start-up
FRAME_RTOL = 1e-4  # [1] rotation matrix entries, same check
ARM_FORCES = np.array([87.0] * 4 + [12.0] * 3)  # [N m] the Panda's joint torque limits
ARM_JOINTS = tuple(range(7))  # PyBullet joint indices of joints 1-7
FINGER_JOINTS = (9, 10)
HAND_LINK = 8  # panda_hand: rotated like the TCP
FLANGE_LINK = 7  # panda_link8
FINGER_GEAR_FORCE = 50.0  # [N] gear constraint coupling the fingers (PyBullet ignores mimic)
COLOURS = {
    "table": (0.45, 0.35, 0.25, 1.0),
    "static_platform": (0.25, 0.25, 0.3, 1.0),
    "goal_platform": (0.2, 0.35, 0.2, 1.0),
    "pedestal": (0.3, 0.3, 0.3, 1.0),
    "turntable": (0.35, 0.35, 0.4, 1.0),
}


@dataclass(frozen=True)
class BlockBody:
    block: int
    name: str
    kind: str
    body: int  # PyBullet body id


class SimWorld:
    """The arena in one PyBullet client (DIRECT, or GUI with sim.gui)."""

    def __init__(self, settings: Settings, *, opponent: bool = True, opponent_plays: bool = False):
        """Build the arena; `opponent` adds the other team's Panda, standing still at its neutral
        pose unless `opponent_plays` (then it is driven like ours, head to head)."""
        self.settings = settings
        self.opponent_plays = opponent and opponent_plays
        self.arena = settings.arena
        self.dt = 1.0 / settings.sim.physics_hz  # [s]
        self.steps = 0
        self.on_step: list = []  # callables run after every physics step (app.viz observers)
        self.turntable_held = False  # a fault holds the disk still (hold_turntable)
        self.gui = settings.sim.gui
        self.realism = WorldRealism.draw(settings)  # the world's truth (settings.realism)
        with c_output_silenced():
            self.p = BulletClient(connection_mode=pb.GUI if self.gui else pb.DIRECT)
        self._wall0 = _time.perf_counter()
        p = self.p
        # stepSimulation bound to the client once: BulletClient looks every call up anew
        self._step_simulation = functools.partial(pb.stepSimulation, physicsClientId=p._client)
        self.egl_plugin = camera.load_egl(p, settings.sim.renderer)  # before any body
        p.setAdditionalSearchPath(pybullet_data.getDataPath())
        p.setGravity(0, 0, -9.81)
        p.setPhysicsEngineParameter(
            fixedTimeStep=self.dt,
            numSolverIterations=settings.sim.solver_iterations,
            solverResidualThreshold=settings.sim.solver_residual,
            numSubSteps=0,
            deterministicOverlappingPairs=1,
        )
        if self.gui:  # the window draws nothing until the arena is built (see _gui_ready)
            p.configureDebugVisualizer(pb.COV_ENABLE_GUI, 0)
            p.configureDebugVisualizer(pb.COV_ENABLE_RENDERING, 0)
        self.names: dict[int, str] = {}
        self.table = self._box("table", TABLE_HALF, (0.3, 0.0, -TABLE_HALF[2]), COLOURS["table"])
        self.static_platform: dict[str, int] = {}
        self.goal_platform: dict[str, int] = {}
        self.goal_top: dict[str, float] = {}  # [m] true top surface z of each goal platform
        for team in layout.TEAMS:
            x, y = layout.static_platform_xy(self.arena, team)
            self.static_platform[team] = self._platform(f"{team}_static_platform", (x, y),
                                                        COLOURS["static_platform"])
            x, y = layout.goal_platform_xy(self.arena, team)
            self.goal_platform[team] = self._platform(f"{team}_goal_platform", (x, y),
                                                      COLOURS["goal_platform"])
            self.goal_top[team] = self._surface_z(f"{team}_goal_platform")
        self.turntable = self._turntable()
        self.robots: dict[str, int] = {}
        for team in layout.TEAMS:
            if team == settings.team or opponent:
                self.robots[team] = self._panda(team)
        self.blocks: dict[str, BlockBody] = {}
        for spec in layout.arena_blocks(self.arena, settings.seed):
            self.blocks[spec.name] = self._block(self._on_true_surface(spec))
        self.settler = (Settler(self, settings.sim.sleep_after_s)
                        if settings.sim.sleep_after_s > 0 else None)
        self.check_kinematics(settings.team)
        if self.gui:
            self._gui_ready()
        self.step(int(round(SETTLE_S / self.dt)))
        self.steps = 0  # the match clock starts after set-up

    def _gui_ready(self) -> None:
        """Turn the window's drawing on, once per physics step. The GUI client serves every
        command from its window's render loop, so by default each command waits for a frame to
        be drawn: with software OpenGL (Mesa's llvmpipe, e.g. under Xvfb) about 10 ms a call,
        which made a match run hundreds of times slower than real time. Drawing once per
        stepSimulation leaves the other calls unblocked; without shadows a frame costs about half.
        Building with drawing off spares a redraw per body made."""
        self.p.configureDebugVisualizer(pb.COV_ENABLE_SINGLE_STEP_RENDERING, 1)
        self.p.configureDebugVisualizer(pb.COV_ENABLE_SHADOWS, 0)  # half the cost of a frame
        self.p.configureDebugVisualizer(pb.COV_ENABLE_RENDERING, 1)

    # -- building ---------------------------------------------------------------------------

    def _surface_z(self, name: str) -> float:
        """[m] true top surface z of a platform or the turntable (nominal + realism's error)."""
        nominal = self.arena.turntable_height if name == "turntable" else self.arena.platform_height
        return nominal + self.realism.surface_dz[name]

    def _platform(self, name: str, xy, rgba) -> int:
        h = self._surface_z(name) / 2
        half = (self.arena.platform_size / 2, self.arena.platform_size / 2, h)
        return self._box(name, half, (xy[0], xy[1], h), rgba)

    def _on_true_surface(self, spec: layout.BlockSpec) -> layout.BlockSpec:
        """The block's start pose raised or lowered with the surface it rests on."""
        if spec.kind == "dynamic":
            surface = "turntable"
        else:
            team = "blue" if spec.block in tags.team_static_blocks("blue") else "red"
            surface = f"{team}_static_platform"
        dz = self.realism.surface_dz[surface]
        if dz == 0.0:
            return spec
        T = spec.T_world_block.copy()
        T[2, 3] += dz
        return layout.BlockSpec(spec.block, spec.name, spec.kind, T)

    def _box(self, name, half, pos, rgba) -> int:
        p = self.p
        col = p.createCollisionShape(pb.GEOM_BOX, halfExtents=half)
        vis = p.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=rgba)
        body = p.createMultiBody(0, col, vis, basePosition=pos)
        p.changeDynamics(body, -1, lateralFriction=SURFACE_FRICTION)
        self.names[body] = name
        return body

    def _turntable(self) -> int:
        """A fixed pedestal and a disk on a revolute joint, velocity-driven, never asleep."""
        p, a = self.p, self.arena
        t = TURNTABLE_DISK_THICKNESS
        top = self._surface_z("turntable")
        ped_h = (top - t) / 2
        ped_col = p.createCollisionShape(pb.GEOM_CYLINDER, radius=0.08, height=2 * ped_h)
        ped_vis = p.createVisualShape(
            pb.GEOM_CYLINDER, radius=0.08, length=2 * ped_h, rgbaColor=COLOURS["pedestal"]
        )
        disk_col = p.createCollisionShape(pb.GEOM_CYLINDER, radius=a.turntable_radius, height=t)
        disk_vis = p.createVisualShape(
            pb.GEOM_CYLINDER, radius=a.turntable_radius, length=t, rgbaColor=COLOURS["turntable"]
        )
        body = p.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=ped_col,
            baseVisualShapeIndex=ped_vis,
            basePosition=(0, 0, ped_h),
            linkMasses=[TURNTABLE_DISK_MASS],
            linkCollisionShapeIndices=[disk_col],
            linkVisualShapeIndices=[disk_vis],
            linkPositions=[(0, 0, top - t / 2 - ped_h)],
            linkOrientations=[(0, 0, 0, 1)],
            linkInertialFramePositions=[(0, 0, 0)],
            linkInertialFrameOrientations=[(0, 0, 0, 1)],
            linkParentIndices=[0],
            linkJointTypes=[pb.JOINT_REVOLUTE],
            linkJointAxis=[(0, 0, 1)],
        )
        p.changeDynamics(body, 0, lateralFriction=TURNTABLE_FRICTION, linearDamping=0,
                         angularDamping=0, jointDamping=0)
        p.changeDynamics(body, -1, activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING)
        p.changeDynamics(body, 0, activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING)
        p.setJointMotorControl2(body, 0, pb.VELOCITY_CONTROL,
                                targetVelocity=self.realism.turntable_target(0.0),
                                force=self.realism.turntable_force)
        self.names[body] = "turntable"
        return body

    def _panda(self, team: str) -> int:
        p = self.p
        x, y = layout.base_xy(self.arena, team)
        body = p.loadURDF("franka_panda/panda.urdf", basePosition=(x, y, 0), useFixedBase=True)
        for j, q in zip(ARM_JOINTS, panda.Q_NEUTRAL):
            p.resetJointState(body, j, float(q))  # set-up only, never during a match
        half = panda.GRIPPER_MAX_WIDTH / 2
        for j in FINGER_JOINTS:
            p.resetJointState(body, j, half)
            p.changeDynamics(body, j, lateralFriction=self.settings.realism.finger_friction)
        couple_fingers(p, body)
        p.setJointMotorControlArray(body, ARM_JOINTS, pb.POSITION_CONTROL,
                                    targetPositions=panda.Q_NEUTRAL.tolist(),
                                    forces=ARM_FORCES.tolist())
        p.setJointMotorControlArray(body, FINGER_JOINTS, pb.POSITION_CONTROL,
                                    targetPositions=[half, half], forces=[20.0, 20.0])
        # A driven arm must never sleep; an opponent standing still at neutral may, which saves
        # a third of the physics time and changes nothing it does.
        driven = team == self.settings.team or self.opponent_plays
        p.changeDynamics(body, -1, activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING if driven
                         else pb.ACTIVATION_STATE_ENABLE_SLEEPING)
        self.names[body] = f"{team}_robot"
        return body

    def _block(self, spec: layout.BlockSpec) -> BlockBody:
        p, a = self.p, self.arena
        mesh = assets.block_mesh(spec.block, a.tag_size, a.block_size,
                                 self.realism.block_tag_errors(spec.block))
        h = a.block_size / 2
        col = p.createCollisionShape(pb.GEOM_BOX, halfExtents=(h, h, h))
        vis = p.createVisualShape(pb.GEOM_MESH, fileName=str(mesh), meshScale=(1, 1, 1))
        T = spec.T_world_block
        body = p.createMultiBody(a.block_mass, col, vis, basePosition=T[:3, 3].tolist(),
                                 baseOrientation=quat_from_matrix(T[:3, :3]))
        p.changeDynamics(body, -1, lateralFriction=BLOCK_FRICTION, restitution=0.0,
                         activationState=pb.ACTIVATION_STATE_ENABLE_SLEEPING)
        self.names[body] = spec.name
        return BlockBody(spec.block, spec.name, spec.kind, body)

    def check_kinematics(self, team: str, q=None) -> None:
        """Raise BackendError unless the URDF's frames match motion.kinematics at q."""
        body = self.robots[team]
        p = self.p
        if q is None:
            q = [p.getJointState(body, j)[0] for j in ARM_JOINTS]
        ours = kinematics.link_frames(q)
        T_base_world = np.linalg.inv(layout.T_world_base(self.arena, team))
        checks = [(i, ours[i]) for i in range(7)] + [(FLANGE_LINK, ours[7])]
        T_hand_tcp = np.eye(4)
        T_hand_tcp[2, 3] = panda.TCP_D
        for link, T_ours in checks + [(HAND_LINK, ours[8] @ np.linalg.inv(T_hand_tcp))]:
            st = p.getLinkState(body, link, computeForwardKinematics=True)
            T = T_base_world @ pose_matrix(st[4], st[5])
            if not (np.allclose(T[:3, 3], T_ours[:3, 3], atol=FRAME_ATOL)
                    and np.allclose(T[:3, :3], T_ours[:3, :3], atol=FRAME_RTOL)):
                raise BackendError(
                    f"URDF link {link} frame disagrees with motion.kinematics at q={list(q)}:\n"
                    f"URDF\n{T}\nkinematics\n{T_ours}"
                )

    # -- clock ------------------------------------------------------------------------------

    @property
    def t(self) -> float:
        """[s] physics time since the end of set-up."""
        return self.steps * self.dt

    def step(self, n: int = 1) -> None:
        """Advance physics by n steps (paced at real time with a GUI)."""
        wobble = self.realism.wobble is not None and not self.turntable_held
        for _ in range(n):
            if wobble:  # the true motor's slowly varying target (realism.turntable_speed_wobble)
                self.p.setJointMotorControl2(
                    self.turntable, 0, pb.VELOCITY_CONTROL, force=self.realism.turntable_force,
                    targetVelocity=self.realism.turntable_target(self.t))
            self._step_simulation()
            self.steps += 1
            if self.settler is not None:
                self.settler.check()
            for f in self.on_step:
                f()
            if self.gui:
                ahead = self.steps * self.dt - (_time.perf_counter() - self._wall0)
                if ahead > 0:
                    _time.sleep(ahead)

    def hold_turntable(self, held: bool, torque: float = 200.0) -> None:
        """Hold the turntable still with up to `torque` [N m] (a fault: a hand on the disk), or
        hand it back to its motor."""
        self.turntable_held = held
        target = 0.0 if held else self.realism.turntable_target(self.t)
        self.p.setJointMotorControl2(self.turntable, 0, pb.VELOCITY_CONTROL, targetVelocity=target,
                                     force=torque if held else self.realism.turntable_force)

    def close(self) -> None:
        try:
            if self.egl_plugin >= 0:
                self.p.unloadPlugin(self.egl_plugin)
                self.egl_plugin = -1
            self.p.disconnect()
        except pb.error:
            pass

    def __enter__(self) -> "SimWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- ground truth -----------------------------------------------------------------------

    def block_pose(self, name: str) -> np.ndarray:
        pos, quat = self.p.getBasePositionAndOrientation(self.blocks[name].body)
        return pose_matrix(pos, quat)

    def block_poses(self) -> dict[str, np.ndarray]:
        """name -> T_world_block (4, 4), ground truth."""
        return {name: self.block_pose(name) for name in self.blocks}

    def block_poses_local(self, team: str) -> dict[str, np.ndarray]:
        """name -> T_base_block in `team`'s robot base frame, ground truth."""
        T_base_world = np.linalg.inv(layout.T_world_base(self.arena, team))
        return {n: T_base_world @ T for n, T in self.block_poses().items()}

    def place_block(self, name: str, T_world_block: np.ndarray) -> None:
        """Teleport a block at rest (test and set-up use only) and wake it."""
        body = self.blocks[name].body
        self.p.resetBasePositionAndOrientation(
            body, T_world_block[:3, 3].tolist(), quat_from_matrix(T_world_block[:3, :3])
        )
        self.p.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0))
        self.wake([body])

    def wake(self, bodies) -> None:
        """Wake bodies (a fault's push: a force alone does not wake a sleeping body), and keep
        the early sleep off them until they have settled afresh."""
        for body in bodies:
            self.p.changeDynamics(body, -1, activationState=pb.ACTIVATION_STATE_WAKE_UP)
            if self.settler is not None:
                self.settler.woken(body)

    def turntable_angle(self) -> float:
        """[rad] the disk's joint angle."""
        return float(self.p.getJointState(self.turntable, 0)[0])

    def contacts(self, body: int) -> list[tuple]:
        return list(self.p.getContactPoints(bodyA=body))

    def forget_finger_contacts(self, robot: int) -> None:
        """Drop the cached contacts between `robot`'s fingers and the blocks they touch (see
        forget_contacts); every gripper command calls it before the fingers move."""
        touching = {cp[2] for link in FINGER_JOINTS
                    for cp in self.p.getContactPoints(bodyA=robot, linkIndexA=link)}
        blocks = sorted(touching & {b.body for b in self.blocks.values()})
        if blocks:
            forget_contacts(self.p, robot, FINGER_JOINTS, blocks)


def couple_fingers(p, body: int) -> int:
    """Couple a Panda's two finger joints with a gear constraint (PyBullet ignores the URDF's
    mimic joint; NOTES: without it a held block slides 6-15 mm); its id."""
    gear = p.createConstraint(body, FINGER_JOINTS[0], body, FINGER_JOINTS[1], pb.JOINT_GEAR,
                              [1, 0, 0], [0, 0, 0], [0, 0, 0])
    p.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=FINGER_GEAR_FORCE)
    return gear


def forget_contacts(p, body: int, links, others) -> None:
    """Drop Bullet's cached contact points between `body`'s `links` and the bodies `others`;
    the next step finds the real ones afresh.

    Bullet keeps up to four points per pair from step to step and refreshes only their
    positions, not their world-frame normals, and it always keeps the deepest point
    (bulletphysics/bullet3#1739). A block squeezed in the fingers keeps the grasp's deepest
    point while hand and block turn together; after a half turn its normal points into the
    block, and opening the fingers presses them deeper along it: the fingers stop 1-2 mm
    off the block at the motor's force and never let go (measured: the releases stuck at
    53 mm, about 1 match in 10). Turning the pair's collision off for one collision pass
    releases its manifold. Only for the pairs that need it: re-creating a pair reorders the
    solver's work, and contact-rich scenes (a finger pressed on the turntable) play out
    measurably differently afterwards.
    """
    pairs = [(link, other) for link in links for other in others]
    for link, other in pairs:
        p.setCollisionFilterPair(body, other, link, -1, 0)
    p.performCollisionDetection()
    for link, other in pairs:
        p.setCollisionFilterPair(body, other, link, -1, 1)


def pose_matrix(pos, quat) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.array(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)
    T[:3, 3] = pos
    return T


def quat_from_matrix(R: np.ndarray) -> list[float]:
    """(x, y, z, w) quaternion of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w = s / 4
        x, y, z = (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        x = s / 4
        w, y, z = (R[2, 1] - R[1, 2]) / s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        y = s / 4
        w, x, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        z = s / 4
        w, x, y = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s
    return [x, y, z, w]
