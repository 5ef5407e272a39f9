"""The PyBullet arena's physical parameters mapped to MuJoCo's, with their sources: the one place
where the two engines' numbers meet.

PyBullet (app.backends.sim.world) gives each body a lateral friction and combines a pair by the
product; MuJoCo's `fricmix` can combine by the geometric mean, so each geom here gets the square
of its PyBullet coefficient and every pair's friction is exactly PyBullet's product
(sqrt(a^2 b^2) = a b). Restitution 0 (PyBullet's blocks) is a critically damped soft contact
(damping ratio 1 in `solref`). PyBullet's solver (sequential impulses, 150 iterations at 240 Hz,
settings.sim) has no MuJoCo counterpart: the MuJoCo solver settings below are the ones the issue
measured a 12-block tower standing with.

Not matched (named, not hidden):
- contact softness: PyBullet's contacts are rigid with ERP/CFM correction, MuJoCo's are soft
  (`solref`, `solimp`): a 12-block tower compresses about 0.04 mm per block in PyBullet and a
  few hundredths of a millimetre more here; blocks settle into surfaces by about 0.1 mm.
- torsional and rolling friction: PyBullet's fingers carry spinning friction 0.1 (panda.urdf)
  against blocks with 0, whose product is 0; MuJoCo's condim 3 has none either, so this matches,
  but only because both are off.
- the arm's motors: PyBullet's POSITION_CONTROL is a motor constraint solved with the contacts
  up to the torque limit; here a PD actuator (ctrl = q + kv/kp dq feeds the velocity forward)
  with the gains of the MuJoCo Menagerie Panda (Apache-2.0, franka_emika_panda/panda.xml) and
  the same torque limits, gravity compensated (the Franka compensates gravity itself; PyBullet's
  constraint motor absorbs it within its force limit).
- the gripper: PyBullet's finger motors run at most robot.gripper_speed and push with the
  commanded force; here each finger's setpoint ramps at that speed and its actuator's force is
  limited to the commanded force (FINGER_KP: 20 N within 20 ms once blocked).
- the robot's look: the camera sees the URDF's collision meshes (its visual meshes cost 6 s
  of compiling); only a finger ever enters the wrist camera's view.
- the fingers: PyBullet's gear constraint (50 N) couples them; here the URDF's mimic joint
  becomes a joint equality, which MuJoCo's URDF import makes itself.
- sleeping: PyBullet lets settled blocks and the still opponent sleep; nothing sleeps here.
- the physics rate: settings.sim.physics_hz (240 Hz) is PyBullet's; MuJoCo steps at TIMESTEP.
"""

from __future__ import annotations

import math

from app.backends.sim import world as pybullet_arena
from settings.realism import NOMINAL_FINGER_FRICTION

# -- solver (issue 34: a 12-block tower with +/-3 mm placement errors drifts 0.3-0.5 mm in 10 s
# with these; with MuJoCo's defaults it falls in 0.6 s) --------------------------------------
TIMESTEP = 1.0 / 480.0  # [s]
INTEGRATOR = "implicitfast"
SOLVER = "newton"
CONE = "elliptic"
IMPRATIO = 10.0  # [1] elliptic cones: frictional over normal impedance (less slip)
ITERATIONS = 100  # [1] MuJoCo's default; Newton converges in a few
CONTACT_SOLREF = (0.005, 1.0)  # [s], [1] time constant, damping ratio 1: no bounce (restitution 0)
CONTACT_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)  # MuJoCo's impedance curve, width [m]
START_OVERLAP = 1e-5  # [m] hand-built stacks start this far into each other (issue 34: exactly
#                       touching cubes can miss their contact at step 0)

# -- friction: PyBullet's coefficient (source) -> MuJoCo's (its square, geometric mix) ----------
FRICMIX = "geometric"


def mujoco_friction(pybullet_friction: float) -> float:
    """[1] the MuJoCo geom friction that, mixed geometrically, gives PyBullet's product."""
    return pybullet_friction ** 2


BLOCK_FRICTION = mujoco_friction(pybullet_arena.BLOCK_FRICTION)  # 0.8 -> block-block 0.64
SURFACE_FRICTION = mujoco_friction(pybullet_arena.SURFACE_FRICTION)  # table and platforms
TURNTABLE_FRICTION = mujoco_friction(pybullet_arena.TURNTABLE_FRICTION)  # block-disk 0.8


def finger_friction(realism_finger_friction: float = NOMINAL_FINGER_FRICTION) -> float:
    """[1] the finger pads' MuJoCo friction for settings.realism.finger_friction (PyBullet's)."""
    return mujoco_friction(realism_finger_friction)


ROBOT_FRICTION = mujoco_friction(1.0)  # the other links: PyBullet's default lateral friction 1

# -- masses and sizes (the same numbers as the PyBullet arena) ---------------------------------
TURNTABLE_DISK_THICKNESS = pybullet_arena.TURNTABLE_DISK_THICKNESS  # [m]
TURNTABLE_DISK_MASS = pybullet_arena.TURNTABLE_DISK_MASS  # [kg]
PEDESTAL_RADIUS = 0.08  # [m] as world.py's
TABLE_HALF = pybullet_arena.TABLE_HALF  # [m]
COLOURS = pybullet_arena.COLOURS

# -- motors -----------------------------------------------------------------------------------
ARM_FORCES = tuple(float(f) for f in pybullet_arena.ARM_FORCES)  # [N m] the Panda's limits
# [N m / rad] and [N m s / rad]: the Menagerie Panda's position gains and damping
ARM_KP = (4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0)
ARM_KV = (450.0, 450.0, 350.0, 350.0, 200.0, 200.0, 200.0)
ARM_ARMATURE = 0.1  # [kg m^2] rotor inertia per joint (Menagerie); PyBullet's URDF has none
FINGER_KP = 20000.0  # [N/m] finger position gain: blocked, 20 N within 20 ms of the ramp
FINGER_KV = 100.0  # [N s/m] about critical for a 0.1 kg finger
FINGER_START_FORCE = 20.0  # [N] each finger's force limit before any command (world.py's)
TURNTABLE_KV = 1000.0  # [N m s/rad] the disk's velocity servo, up to the realism torque limit

# -- rendering (issue 34: 58-95 ms a frame with these off, 0.7-0.9 s with shadows) ------------
HEADLIGHT_AMBIENT = (0.45, 0.45, 0.45)  # [1] flat light, the tags' black and white apart
HEADLIGHT_DIFFUSE = (0.55, 0.55, 0.55)
OFFSCREEN_SAMPLES = 0  # [1] no multisampling
OFFSCREEN_MAX = (1920, 1080)  # [px] the offscreen buffer: the largest camera settings.sim allows
ROBOT_RGBA = (0.9, 0.9, 0.9, 1.0)  # the links (drawn from their collision meshes)
FINGER_RGBA = (0.3, 0.3, 0.3, 1.0)

# -- names and groups -------------------------------------------------------------------------
COLLISION_GROUP = 3  # geom group of collision-only geoms (never drawn)
WORLD_BIT = 1  # contype bit of the arena; each robot has its own (no self-collision, as PyBullet)
ROBOT_BITS = {"blue": 2, "red": 4}
DEG = math.pi / 180.0
