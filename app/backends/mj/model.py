"""The arena of DESIGN section 1 as one MuJoCo model, built with `MjSpec`: table, platforms,
turntable, the 16 tagged blocks posed from the seed (`app.backends.sim.layout`) and the Pandas
from the URDF the PyBullet arena loads (pybullet_data's franka_panda, the same frames and
meshes), each with its actuators. Parameters come from `app.backends.mj.params`.

Every thing in the arena gets an object id as PyBullet would give it a body id, and every
robot link its PyBullet link index (panda_link0 -1, panda_link1-7 0-6, link8 7, hand 8, the
fingers 9 and 10): the engine-independent rules written over PyBullet's ids (the safety
monitor's) read MuJoCo's contacts in those terms.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from app.backends.mj import params as P
from app.backends.sim import assets, layout
from motion import panda

URDF_LINKS = {"panda_link0": -1, **{f"panda_link{i + 1}": i for i in range(7)},
              "panda_link8": 7, "panda_hand": 8, "panda_leftfinger": 9, "panda_rightfinger": 10,
              "panda_grasptarget": 11}  # MuJoCo body name -> PyBullet link index
ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")


def panda_urdf() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"


def panda_spec() -> mujoco.MjSpec:
    """The Panda from the PyBullet arena's URDF (issue 34: `package://` stripped, MuJoCo's
    compiler told to keep the static links). Its collision meshes are what the camera sees: the
    visual meshes cost 6 s of compiling (measured) for a hand that is never in view."""
    path = panda_urdf()
    text = path.read_text().replace("package://", "")
    compiler = (f'<mujoco><compiler meshdir="{path.parent}" strippath="false" '
                'discardvisual="true" fusestatic="false"/></mujoco>')
    text = re.sub(r"(<robot[^>]*>)", lambda m: m.group(1) + compiler, text, count=1)
    return mujoco.MjSpec.from_string(text)


@dataclass
class Index:
    """Object ids (PyBullet-like body ids) and what MuJoCo calls them."""

    names: dict[int, str] = field(default_factory=dict)  # object id -> name (world.names)
    table: int = 0
    static_platform: dict[str, int] = field(default_factory=dict)
    goal_platform: dict[str, int] = field(default_factory=dict)
    turntable: int = 0
    robots: dict[str, int] = field(default_factory=dict)
    blocks: dict[str, int] = field(default_factory=dict)  # block name -> object id
    # filled after compiling: per MuJoCo body id, (object id, link index)
    body_object: np.ndarray | None = None
    body_link: np.ndarray | None = None

    def add(self, name: str) -> int:
        oid = len(self.names)
        self.names[oid] = name
        return oid


WORLD_BITS = (P.WORLD_BIT, P.WORLD_BIT | sum(P.ROBOT_BITS.values()))  # touches everything


def _contact_geom(g, friction: float, bits: tuple[int, int] = WORLD_BITS) -> None:
    """Sliding friction (params' mapping; condim 3: no torsional or rolling friction), the
    contact softness and the collision bits (contype, conaffinity)."""
    g.friction = [friction, 0.0, 0.0]
    g.solref = list(P.CONTACT_SOLREF)
    g.solimp = list(P.CONTACT_SOLIMP)
    g.contype, g.conaffinity = bits


def _options(spec: mujoco.MjSpec) -> None:
    o = spec.option
    o.timestep = P.TIMESTEP
    o.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    o.solver = mujoco.mjtSolver.mjSOL_NEWTON
    o.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    o.impratio = P.IMPRATIO
    o.iterations = P.ITERATIONS
    o.fricmix = mujoco.mjtFricMix.mjFRICMIX_GEOMETRIC
    o.gravity = [0.0, 0.0, -9.81]
    v = spec.visual
    v.headlight.ambient = list(P.HEADLIGHT_AMBIENT)
    v.headlight.diffuse = list(P.HEADLIGHT_DIFFUSE)
    v.headlight.specular = [0.0, 0.0, 0.0]
    v.quality.offsamples = P.OFFSCREEN_SAMPLES
    v.global_.offwidth, v.global_.offheight = P.OFFSCREEN_MAX


def _box(spec, index: Index, name: str, half, pos, rgba, friction=P.SURFACE_FRICTION) -> int:
    oid = index.add(name)
    body = spec.worldbody.add_body(name=name, pos=list(pos))
    g = body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half), rgba=list(rgba))
    _contact_geom(g, friction)
    return oid


def _turntable(spec, index: Index, top: float, radius: float, torque: float) -> int:
    oid = index.add("turntable")
    t = P.TURNTABLE_DISK_THICKNESS
    ped_h = (top - t) / 2
    ped = spec.worldbody.add_body(name="pedestal", pos=[0, 0, ped_h])
    g = ped.add_geom(name="pedestal", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                     size=[P.PEDESTAL_RADIUS, ped_h, 0], rgba=list(P.COLOURS["pedestal"]))
    _contact_geom(g, P.SURFACE_FRICTION)
    disk = spec.worldbody.add_body(name="turntable", pos=[0, 0, top - t / 2])
    disk.add_joint(name="turntable", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1])
    g = disk.add_geom(name="turntable", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                      size=[radius, t / 2, 0], rgba=list(P.COLOURS["turntable"]),
                      mass=P.TURNTABLE_DISK_MASS)
    _contact_geom(g, P.TURNTABLE_FRICTION)
    a = spec.add_actuator(name="turntable", target="turntable")
    a.trntype = mujoco.mjtTrn.mjTRN_JOINT
    a.set_to_velocity(kv=P.TURNTABLE_KV)
    a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    a.forcerange = [-torque, torque]  # [N m] realism.turntable_max_torque (or ample)
    return oid


def _panda(spec, index: Index, team: str, arena, finger_friction: float) -> int:
    oid = index.add(f"{team}_robot")
    child = panda_spec()
    bit = P.ROBOT_BITS[team]
    others = sum(b for t, b in P.ROBOT_BITS.items() if t != team)
    for g in child.geoms:
        finger = g.parent.name in ("panda_leftfinger", "panda_rightfinger")
        _contact_geom(g, finger_friction if finger else P.ROBOT_FRICTION,
                      (bit, P.WORLD_BIT | others))
        g.rgba = list(P.FINGER_RGBA if finger else P.ROBOT_RGBA)
    for b in child.bodies:
        b.gravcomp = 1.0  # the Franka compensates its own weight
    for name, kp, kv, tau in zip(ARM_JOINTS, P.ARM_KP, P.ARM_KV, P.ARM_FORCES):
        child.joint(name).armature = P.ARM_ARMATURE
        a = child.add_actuator(name=name, target=name)
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        # force = kp (ctrl - q) - kv dq: ctrl = q_target + kv / kp dq_target feeds velocity forward
        a.set_to_position(kp=kp, kv=kv)
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = [-tau, tau]
    for name in FINGER_JOINTS:
        a = child.add_actuator(name=name, target=name)
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        a.set_to_position(kp=P.FINGER_KP, kv=P.FINGER_KV)
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = [-P.FINGER_START_FORCE, P.FINGER_START_FORCE]
    x, y = layout.base_xy(arena, team)
    frame = spec.worldbody.add_frame(pos=[float(x), float(y), 0.0])
    spec.attach(child, prefix=f"{team}/", frame=frame)
    return oid


def _block(spec, index: Index, blockspec: layout.BlockSpec, arena, errors) -> int:
    oid = index.add(blockspec.name)
    mesh_path = assets.block_mesh(blockspec.block, arena.tag_size, arena.block_size, errors)
    png = mesh_path.with_suffix(".png")
    name = blockspec.name
    spec.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, file=str(png))
    mat = spec.add_material(name=name)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = name
    mat.specular = 0.0
    mat.shininess = 0.0
    spec.add_mesh(name=name, file=str(mesh_path))
    T = blockspec.T_world_block
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, T[:3, :3].reshape(-1))
    body = spec.worldbody.add_body(name=name, pos=T[:3, 3].tolist(), quat=quat.tolist())
    body.add_freejoint(name=name)
    h = arena.block_size / 2
    g = body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=[h, h, h],
                      mass=arena.block_mass, group=P.COLLISION_GROUP)
    _contact_geom(g, P.BLOCK_FRICTION)
    v = body.add_geom(name=f"{name}/tags", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name,
                      material=name, contype=0, conaffinity=0, mass=0.0)
    v.group = 1
    return oid


def build(settings, realism, opponent: bool = True) -> tuple[mujoco.MjModel, Index]:
    """The compiled arena for `settings` (our team's) and `realism` (its WorldRealism draw);
    `opponent`: the other team's Panda stands there too."""
    a = settings.arena
    spec = mujoco.MjSpec()
    spec.modelname = "panda-stacker arena"
    spec.compiler.degree = False
    _options(spec)
    index = Index()
    dz = realism.surface_dz
    index.table = _box(spec, index, "table", P.TABLE_HALF, (0.3, 0.0, -P.TABLE_HALF[2]),
                       P.COLOURS["table"])
    for team in layout.TEAMS:
        for kind, xy, store in (("static", layout.static_platform_xy(a, team),
                                 index.static_platform),
                                ("goal", layout.goal_platform_xy(a, team), index.goal_platform)):
            name = f"{team}_{kind}_platform"
            h = (a.platform_height + dz[name]) / 2
            store[team] = _box(spec, index, name, (a.platform_size / 2, a.platform_size / 2, h),
                               (xy[0], xy[1], h), P.COLOURS[f"{kind}_platform"])
    index.turntable = _turntable(spec, index, a.turntable_height + dz["turntable"],
                                 a.turntable_radius, realism.turntable_force)
    fingers = P.finger_friction(settings.realism.finger_friction)
    for team in layout.TEAMS:
        if team == settings.team or opponent:
            index.robots[team] = _panda(spec, index, team, a, fingers)
    for blockspec in layout.arena_blocks(a, settings.seed):
        blockspec = on_true_surface(blockspec, dz)
        index.blocks[blockspec.name] = _block(spec, index, blockspec, a,
                                              realism.block_tag_errors(blockspec.block))
    for team in layout.TEAMS:  # the wrist cameras, posed at every frame (app.backends.mj.camera)
        if team in index.robots:
            spec.worldbody.add_camera(name=f"{team}/wrist", fovy=45.0)
    model = spec.compile()
    _map_bodies(model, index)
    return model, index


def on_true_surface(spec: layout.BlockSpec, surface_dz: dict[str, float]) -> layout.BlockSpec:
    """The block's start pose raised or lowered with the surface it rests on (world.py's)."""
    from app import tags

    if spec.kind == "dynamic":
        surface = "turntable"
    else:
        team = "blue" if spec.block in tags.team_static_blocks("blue") else "red"
        surface = f"{team}_static_platform"
    dz = surface_dz[surface]
    if dz == 0.0:
        return spec
    T = spec.T_world_block.copy()
    T[2, 3] += dz
    return layout.BlockSpec(spec.block, spec.name, spec.kind, T)


def _map_bodies(model: mujoco.MjModel, index: Index) -> None:
    obj = np.full(model.nbody, -1, dtype=np.int64)
    link = np.full(model.nbody, -1, dtype=np.int64)
    by_name = {name: oid for oid, name in index.names.items()}
    for b in range(model.nbody):
        name = model.body(b).name
        if "/" in name:
            team, rest = name.split("/", 1)
            if rest in URDF_LINKS:
                obj[b], link[b] = index.robots[team], URDF_LINKS[rest]
                continue
        if name == "pedestal":
            obj[b], link[b] = index.turntable, -1
        elif name == "turntable":
            obj[b], link[b] = index.turntable, 0
        elif name in by_name:
            obj[b] = by_name[name]
    index.body_object, index.body_link = obj, link


def neutral_fingers() -> float:
    """[m] each finger's opening at set-up (the hand wide open)."""
    return panda.GRIPPER_MAX_WIDTH / 2
