"""The PyBullet backend: arena layout, textures, camera model, referee, monitor and a real pick."""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose

from app import tags
from states.robot import Robot, SafetyError
from app.backends.sim import assets, camera, layout, monitor, referee
from motion import kinematics, panda
from motion.trajectory import Trajectory
from settings.model import Settings

LAYOUT_ATOL = 1e-9  # [m] computed platform centres vs DESIGN's numbers
DESIGN_ATOL = 5e-4  # [m] DESIGN's table is given to the millimetre
FX_ATOL = 0.1  # [px] focal length vs NOTES' 493.9
VFOV_ATOL = 0.05  # [deg] vertical FOV vs NOTES' 48.8
CORNER_MEAN_PX = 0.3  # [px] mean offset of detected tag corners from the pinhole projection
CORNER_MAX_PX = 2.0  # [px] worst detected corner vs projection
RIDE_DRIFT = 0.002  # [m] dynamic block drift relative to the disk over 120 s
TOWER_CREEP = 0.002  # [m] 12-block tower movement over 60 s
SETTLE_S = 1.0  # [s] physics after a hand-built scene before scoring
PLACE_ATOL = 0.003  # [m] placed block centre vs target (the 3 mm)
SLIP_ATOL = 0.001  # [m] held block movement in the gripper frame while carried
CHARGE_SLEEP_S = 0.1  # [s] controller "compute" between two backend calls
SHORT_THINKS = 30  # [1] compute bursts of a third of a physics step each
FINGERTIP_ATOL = 0.0015  # [m] lowest finger vertex vs motion.panda's fingertip allowance


def _settings(seed: int = 0, **sim) -> Settings:
    s = Settings(seed=seed)
    s.sim.charge_compute = False
    for k, v in sim.items():
        setattr(s.sim, k, v)
    return s


# -- pure: layout, textures, intrinsics --------------------------------------------------------


def test_platforms_match_design_table():
    """Robot-local = world - base offset reproduces DESIGN's platform and turntable numbers."""
    a = Settings().arena
    assert_allclose(layout.static_platform_xy(a, "blue"), (0.562, 1.159), atol=LAYOUT_ATOL)
    assert_allclose(layout.goal_platform_xy(a, "blue"), (0.562, 0.821), atol=LAYOUT_ATOL)
    assert_allclose(layout.static_platform_xy(a, "red"), (0.562, -1.159), atol=LAYOUT_ATOL)
    assert_allclose(layout.goal_platform_xy(a, "red"), (0.562, -0.821), atol=LAYOUT_ATOL)
    for team, turntable_local in (("blue", (0, -0.99)), ("red", (0, 0.99))):
        assert_allclose(-layout.base_xy(a, team), turntable_local, atol=LAYOUT_ATOL, err_msg=team)


def test_same_seed_same_layout_and_another_seed_differs():
    """The block layout is a function of the seed alone."""
    a = Settings().arena
    one, again, other = (layout.arena_blocks(a, s) for s in (7, 7, 8))
    for x, y in zip(one, again):
        assert_allclose(x.T_world_block, y.T_world_block, err_msg=x.name)
    assert max(np.abs(x.T_world_block - y.T_world_block).max() for x, y in zip(one, other)) > 1e-3


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_layout_follows_section_one(seed):
    """Static blocks sit in their team's noisy 2 x 2 grid, dynamic ones on the ring, a face up."""
    a = Settings().arena
    specs = layout.arena_blocks(a, seed)
    assert [s.block for s in specs] == list(range(16))
    h = a.block_size / 2
    for s in specs:
        T = s.T_world_block
        assert np.isclose(np.abs(T[2, :3]).max(), 1.0), f"{s.name}: no face points up"
        assert T[2, 3] - (a.platform_height + h) < 1e-3, s.name
        if s.kind == "static":
            team = "blue" if s.block in tags.team_static_blocks("blue") else "red"
            d = np.abs(T[:2, 3] - layout.static_platform_xy(a, team))
            assert np.all(np.abs(d - a.static_grid_half) <= a.static_noise + 1e-12), s.name
        else:
            r = math.hypot(*T[:2, 3])
            assert abs(r - a.dynamic_radius) <= a.dynamic_radius_noise + 1e-12, s.name


def test_cube_mesh_maps_each_face_texture_upright():
    """On every face the texture's right edge is the tag's +x and its top edge the tag's +y."""
    text = assets.cube_obj(0.05, "x.mtl", 100)
    rows = [line.split() for line in text.splitlines()]
    v = np.array([list(map(float, r[1:])) for r in rows if r and r[0] == "v"])
    vt = np.array([list(map(float, r[1:])) for r in rows if r and r[0] == "vt"])
    for f in range(tags.FACES):
        T = tags.T_block_tag(f, 0.05)
        local = (v[4 * f : 4 * f + 4] - T[:3, 3]) @ T[:3, :2]  # (tag x, tag y) of each corner
        uv = vt[4 * f : 4 * f + 4]
        u_face = uv[:, 0] * tags.FACES - f
        assert np.all(np.sign(local[:, 0]) == np.sign(u_face - 0.5)), f"face {f}: u mirrored"
        assert np.all(np.sign(local[:, 1]) == np.sign(uv[:, 1] - 0.5)), f"face {f}: v mirrored"
        assert np.all((u_face > 0) & (u_face < 1)), f"face {f} samples outside its sixth"


def test_atlas_faces_decode_as_their_tags():
    """Each sixth of a block's atlas decodes as tag 6 * block + face (yellow tint included)."""
    det = cv2.aruco.ArucoDetector(tags.aruco_dictionary())
    for block in (0, 9):
        atlas = assets.atlas_image(block, 0.03773, 0.05)
        P = atlas.shape[0]
        for f in range(tags.FACES):
            face = cv2.cvtColor(atlas[:, f * P : (f + 1) * P], cv2.COLOR_RGB2GRAY)
            face = cv2.copyMakeBorder(face, 20, 20, 20, 20, cv2.BORDER_CONSTANT, value=255)
            _, ids, _ = det.detectMarkers(face)
            assert ids is not None and ids.ravel().tolist() == [tags.tag_id(block, f)], (block, f)


def test_intrinsics_convert_horizontal_fov():
    """78 degrees horizontal at 800 x 448 gives fx = fy = 493.9 px and 48.8 degrees vertically."""
    K = camera.intrinsics(800, 448, 78.0)
    assert_allclose([K[0, 0], K[1, 1]], [493.9, 493.9], atol=FX_ATOL)
    assert_allclose(camera.vertical_fov_deg(800, 448, 78.0), 48.8, atol=VFOV_ATOL)


# -- simulation ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def world():
    from app.backends.sim import SimWorld

    w = SimWorld(_settings(seed=3))
    yield w
    w.close()


def _stack(world, names, team="blue", xy=None):
    """Teleport blocks into an aligned tower; park every other block on the table."""
    a = world.arena
    x, y = layout.goal_platform_xy(a, team) if xy is None else xy
    parked = [n for n in world.blocks if n not in names]
    for i, n in enumerate(parked):
        T = np.eye(4)
        T[:3, 3] = (-0.6 + 0.08 * (i % 4), -0.5 + 0.08 * (i // 4), a.block_size / 2 + 1e-4)
        world.place_block(n, T)
    for k, n in enumerate(names):
        T = np.eye(4)
        T[:3, 3] = (x, y, a.platform_height + a.block_size * (k + 0.5) + 1e-4)
        world.place_block(n, T)
    world.step(int(SETTLE_S / world.dt))


STATIC_BLUE = [f"cube{i}_static" for i in range(4)]
DYNAMIC = [f"cube{i}_dynamic" for i in range(8, 16)]


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_referee_scores_hand_built_towers(world):
    """4 static = 4,000; 4 static + 4 dynamic = 28,000; table or wrong platform = 0."""
    _stack(world, STATIC_BLUE)
    s = referee.score(world, "blue")
    assert s.total == 4000 and s.stacked == {"static": 4, "dynamic": 0}, s
    assert [b.altitude_mm for b in s.blocks] == [25.0, 75.0, 125.0, 175.0]
    _stack(world, STATIC_BLUE + DYNAMIC[:4])
    s = referee.score(world, "blue")
    assert s.total == 28000 and s.stacked == {"static": 4, "dynamic": 4}, s
    assert referee.score(world, "red").total == 0, "blue's tower scored for red"
    _stack(world, [])
    assert referee.score(world, "blue").total == 0, "blocks on the table scored"
    _stack(world, STATIC_BLUE, team="red")
    assert referee.score(world, "blue").total == 0, "a tower on red's platform scored for blue"
    assert referee.score(world, "red").total == 4000


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_twelve_block_tower_stands_sixty_seconds(world):
    """A 12-block tower on the goal platform moves under 2 mm in 60 s and scores 68,000."""
    _stack(world, STATIC_BLUE + DYNAMIC)
    before = world.block_poses()
    world.step(int(60.0 / world.dt))
    after = world.block_poses()
    creep = max(np.linalg.norm(after[n][:3, 3] - before[n][:3, 3]) for n in STATIC_BLUE + DYNAMIC)
    assert creep < TOWER_CREEP, f"tower crept {creep * 1000:.2f} mm"
    assert referee.score(world, "blue").total == 68000


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_monitor_counts_arm_contact_and_refuses_limits(world):
    """Fingertips sit where FK says; a forearm contact counts; a trajectory past a limit fails."""
    from app.backends.sim import SimRobot

    robot = SimRobot(world)
    T_tcp = kinematics.forward(robot.joint_state().q)
    fingers = robot.gripper_state().positions
    for link, side, opening in zip((9, 10), (1.0, -1.0), fingers):  # along the TCP's +y, -y
        tip = T_tcp[:3, 3] + T_tcp[:3, :3] @ (0.0, side * opening, panda.FINGERTIP_HALF_LENGTH)
        tip_z = tip[2]
        assert abs(robot.monitor.lowest_point(link) - tip_z) < FINGERTIP_ATOL, link
    T_link = np.eye(4)
    T_link[:3, 3] = world.p.getLinkState(robot.body, 4)[4]  # panda_link5 at neutral
    world.place_block("cube15_dynamic", T_link)
    robot.wait(0.05)
    report = robot.safety_report()
    assert report["counts"]["contact"] >= 1, report
    assert "cube15_dynamic" in report["events"][0]["detail"], report
    # a finger bumping a block with the hand wide open pushes it: a contact, not a grasp
    assert sum(robot.gripper_state().positions) >= monitor.BUMP_WIDTH
    before = report["counts"]["contact"]
    T_finger = np.eye(4)
    T_finger[:3, 3] = world.p.getLinkState(robot.body, 9)[4]
    world.place_block("cube14_dynamic", T_finger)
    robot.wait(0.05)
    report = robot.safety_report()
    assert report["counts"]["contact"] > before, report
    assert any("link 9 touches cube14_dynamic" in e["detail"] for e in report["events"]), report
    # a breach's detail says where the block sits against the hand: centre in the TCP frame,
    # tilt from upright, finger width (the TCP from our FK, in the world through the layout)
    T_world_tcp = layout.T_world_base(world.arena, robot.team) @ kinematics.forward(
        robot.joint_state().q)
    tilt = np.eye(4)
    tilt[:3, :3] = cv2.Rodrigues(np.array([math.radians(12.0), 0.0, 0.0]))[0]
    T_block = T_world_tcp.copy()
    T_block[:3, 3] = T_world_tcp[:3, 3] + T_world_tcp[:3, :3] @ (0.004, -0.007, 0.021)
    T_block[:3, :3] = tilt[:3, :3]  # world-upright but for 12 deg about world x
    world.place_block("cube11_dynamic", T_block)
    where = robot.monitor.block_in_hand(world.blocks["cube11_dynamic"].body)
    assert where.startswith("centre at TCP (4, -7, 21) mm, tilted 12 deg, fingers "), where
    assert f"fingers {1000 * sum(robot.gripper_state().positions):.0f} mm" in where, where
    # a block in hand carried into a block on the turntable knocks it off: a contact; the same
    # touch off the turntable (on the tower, say) is not (the contact query is scripted here,
    # the poses are the world's)
    mon = robot.monitor
    held, other = world.blocks["cube13_dynamic"].body, world.blocks["cube12_dynamic"].body
    mon.held_blocks = lambda contacts=None: {held}
    mon._contacts_of = lambda bodyA: [(0, bodyA, other, -1, -1)] if bodyA == held else []
    before = robot.safety_report()["counts"]["contact"]
    T_ring = np.eye(4)
    T_ring[:3, 3] = (0.2, 0.0, world.arena.turntable_height + world.arena.block_size / 2)
    world.place_block("cube12_dynamic", T_ring)
    mon.check_state(robot.time())
    report = robot.safety_report()
    assert report["counts"]["contact"] == before + 1, report
    assert any("the block in hand touches cube12_dynamic" in e["detail"]
               for e in report["events"]), report
    T_off = T_ring.copy()
    T_off[:3, 3] = (0.6, 0.9, 0.5)  # nowhere near the turntable
    world.place_block("cube12_dynamic", T_off)
    mon.check_state(robot.time())
    mon.check_state(robot.time())
    assert robot.safety_report()["counts"]["contact"] == before + 1
    q = np.tile(robot.joint_state().q, (3, 1))
    q[1:, 3] = panda.Q_MAX[3] + 0.01
    traj = Trajectory(1 / 240, q, np.zeros_like(q), np.zeros_like(q))
    with pytest.raises(SafetyError, match="joint limits"):
        robot.execute(traj)
    assert robot.safety_report()["counts"]["joint_limit"] == 1
    q0 = robot.joint_state().q
    fast = np.vstack([q0, q0 + 0.05])  # 0.05 rad in one 1/240 s sample: 12 rad/s
    dq = np.vstack([np.zeros(7), np.full(7, 0.05 * 240)])
    with pytest.raises(SafetyError, match="refused by the simulator.*velocity"):
        robot.execute(Trajectory(1 / 240, fast, dq, np.zeros_like(fast)))
    assert_allclose(robot.joint_state().q, q0, atol=1e-3, err_msg="nothing was streamed")


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_same_seed_same_world_and_turntable_carries_blocks_120s():
    """Worlds built from one seed agree; dynamic blocks ride the disk 120 s without loss."""
    from app.backends.sim import SimWorld

    with SimWorld(_settings(seed=5), opponent=False) as w:
        start = w.block_poses()
        with SimWorld(_settings(seed=5), opponent=False) as twin:
            for n, T in twin.block_poses().items():
                assert_allclose(T, start[n], atol=1e-9, err_msg=n)
        a0 = w.turntable_angle()
        w.step(int(120.0 / w.dt))
        turned = w.turntable_angle() - a0
        assert_allclose(turned, w.arena.turntable_speed * 120.0, rtol=0.01)
        c, s = math.cos(turned), math.sin(turned)
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        end = w.block_poses()
        for n in DYNAMIC:
            drift = np.linalg.norm(Rz @ start[n][:3, 3] - end[n][:3, 3])
            assert drift < RIDE_DRIFT, f"{n} drifted {drift * 1000:.1f} mm off the disk's motion"


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("renderer", ["tiny", "egl"])
def test_camera_projection_matches_pinhole_model(renderer):
    """Tag corners detected in a wrist frame land where K and T_base_camera project them."""
    from app.backends.sim import SimRobot, SimWorld

    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(tags.aruco_dictionary(), params)
    with SimWorld(_settings(seed=1, renderer=renderer), opponent=False) as w:
        if renderer == "egl" and w.egl_plugin < 0:
            pytest.skip("the EGL plugin does not load here (TinyRenderer is the fallback)")
        s = w.arena.tag_size / 2
        square = np.array([[-s, s, 0, 1], [s, s, 0, 1], [s, -s, 0, 1], [-s, -s, 0, 1]], float)
        robot = SimRobot(w)
        assert isinstance(robot, Robot)
        T_world_base = layout.T_world_base(w.arena, "blue")
        T_cam = T_world_base @ robot.T_base_camera()
        for i, name in enumerate(["cube0_static", "cube1_static", "cube9_dynamic"]):
            T = np.eye(4)  # on the table under the camera, +z face up
            T[:3, :3] = layout.rpy_matrix(0, 0, 0.4 * i)
            T[:3, 3] = T_cam[:3, 3] + T_cam[:3, :3] @ [0.08 * (i - 1), 0.04 * (i - 1), 0]
            T[2, 3] = w.arena.block_size / 2
            w.place_block(name, T)
        robot.wait(0.5)
        frame = robot.camera()
        assert frame.image.shape == (448, 800, 3)
        corners, ids, _ = det.detectMarkers(cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY))
        found = {} if ids is None else dict(zip(ids.ravel().tolist(), corners))
        offsets = []
        for name in ["cube0_static", "cube1_static", "cube9_dynamic"]:
            block = w.blocks[name].block
            tag = tags.tag_id(block, 0)
            assert tag in found, f"tag {tag} of {name} not detected; found {sorted(found)}"
            T_world_tag = w.block_pose(name) @ tags.T_block_tag(0, w.arena.block_size)
            uv = camera.project(frame.K, T_world_base @ frame.T_base_camera,
                                (T_world_tag @ square.T).T[:, :3])
            offsets.append(found[tag][0] - uv)
        offsets = np.concatenate(offsets)
        assert np.all(np.abs(offsets.mean(axis=0)) < CORNER_MEAN_PX), offsets.mean(axis=0)
        assert np.abs(offsets).max() < CORNER_MAX_PX, offsets


def _min_jerk(qa, qb, speed=1.0, dt=1 / 240) -> Trajectory:
    """A rest-to-rest quintic joint move peaking at `speed` [rad/s] on the longest joint."""
    T = max(0.3, 1.875 * float(np.abs(qb - qa).max()) / speed)
    n = int(math.ceil(T / dt)) + 1
    s = np.linspace(0.0, 1.0, n)
    dT = T / (n - 1)
    p = 10 * s**3 - 15 * s**4 + 6 * s**5
    v = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
    a = (60 * s - 180 * s**2 + 120 * s**3) / T**2
    d = qb - qa
    return Trajectory(dT, qa + np.outer(p, d), np.outer(v, d), np.outer(a, d))


def _top_down(p, yaw: float = 0.0) -> np.ndarray:
    """TCP pose at p pointing straight down, its x axis at yaw [rad] about world z."""
    T = np.eye(4)
    T[:3, 0] = (math.cos(yaw), math.sin(yaw), 0.0)
    T[:3, 2] = (0.0, 0.0, -1.0)
    T[:3, 1] = np.cross(T[:3, 2], T[:3, 0])
    T[:3, 3] = p
    return T


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_scripted_pick_and_place_lands_within_3mm():
    """IK + min-jerk moves pick a static block and place it on the goal platform within 3 mm."""
    from app.backends.sim import SimRobot, SimWorld

    with SimWorld(_settings(seed=2)) as w:
        robot = SimRobot(w)
        name = "cube2_static"
        T_block = w.block_poses_local("blue")[name]
        side = next(T_block[:3, i] for i in range(3) if abs(T_block[2, i]) < 0.5)
        yaw = (math.atan2(side[1], side[0]) + math.pi / 4) % (math.pi / 2) - math.pi / 4

        def move(p, speed=1.0):
            q0 = robot.joint_state().q
            q1 = kinematics.inverse(_top_down(p, yaw), q0)
            result = robot.execute(_min_jerk(q0, q1, speed), deadline=robot.time() + 10.0)
            assert result.ok, result

        def T_tcp_block():
            T_tcp = kinematics.forward(robot.joint_state().q)
            return np.linalg.inv(T_tcp) @ w.block_poses_local("blue")[name]

        grasp = T_block[:3, 3]
        move(grasp + [0, 0, 0.08])
        move(grasp, 0.3)
        held = robot.gripper(0.0, 20.0, deadline=robot.time() + 2.0)
        assert 0.045 < held.width < 0.055, held
        grip = T_tcp_block()
        move(grasp + [0, 0, 0.10], 0.3)
        gx, gy = w.arena.goal_platform_xy
        target = np.array([gx, gy, w.arena.platform_height + w.arena.block_size / 2])
        move(target + [0, 0, 0.10])
        slip = np.linalg.norm(T_tcp_block()[:3, 3] - grip[:3, 3])
        assert slip < SLIP_ATOL, f"block slipped {slip * 1000:.2f} mm in the gripper"
        move(target + [0, 0, 0.003], 0.3)
        robot.gripper(0.08, 20.0, deadline=robot.time() + 2.0)
        move(target + [0, 0, 0.10], 0.3)
        robot.wait(0.5)
        placed = w.block_poses_local("blue")[name][:3, 3]
        assert np.linalg.norm(placed - target) < PLACE_ATOL, f"placed at {placed}, target {target}"
        assert robot.safety_report()["violations"] == 0, robot.safety_report()
        assert referee.score(w, "blue").total == 250


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_compute_time_advances_the_clock_only_when_charged():
    """Wall time spent between backend calls becomes backend time with sim.charge_compute."""
    from app.backends.sim import SimRobot, SimWorld

    for charge in (True, False):
        s = _settings(seed=0, charge_compute=charge)
        with SimWorld(s, opponent=False) as w:
            robot = SimRobot(w)
            t0 = robot.time()
            time.sleep(CHARGE_SLEEP_S)
            advanced = robot.time() - t0
            if charge:
                assert advanced >= CHARGE_SLEEP_S - w.dt, advanced
            else:
                assert advanced == 0.0, advanced
            if charge:
                # many thinks shorter than one physics step must add up, not vanish
                t0, short = robot.time(), w.dt / 3
                for _ in range(SHORT_THINKS):
                    time.sleep(short)
                    robot.time()
                assert robot.time() - t0 >= SHORT_THINKS * short - w.dt
                # the application's own work (display, referee) is not charged
                t0 = robot.time()
                with robot.uncharged():
                    time.sleep(CHARGE_SLEEP_S)
                assert robot.time() - t0 < CHARGE_SLEEP_S / 2


# -- PyBullet's stale finger contacts --------------------------------------------------------

STALE_TILT = 0.4  # [rad] hand tilted off straight down (joint 6), as in a turntable grasp
STALE_FRICTION = 0.6  # [1] fingers' and block's: one scene in which the fault shows (it hangs
# on the details; with the arena's frictions this one lets go, the arena's stuck releases were
# other scenes)
OPEN_ATOL = 0.001  # [m] per finger, fully open vs the joint limit


def _held_block_turned_half_round(forget: bool) -> float:
    """A bare Panda (world.py's finger coupling and arm torques) squeezes a block, swings it half a
    turn about the base (joint 1, as from the turntable to the tower), then opens at 20 N,
    with or without world.forget_contacts first; [m] one finger's opening afterwards."""
    import pybullet as pb
    import pybullet_data
    from pybullet_utils.bullet_client import BulletClient

    from app.backends.sim import world as sim_world

    p = BulletClient(pb.DIRECT)
    try:
        p.setAdditionalSearchPath(pybullet_data.getDataPath())
        p.setPhysicsEngineParameter(fixedTimeStep=1 / 240, numSolverIterations=150,
                                    deterministicOverlappingPairs=1)
        robot = p.loadURDF("franka_panda/panda.urdf", useFixedBase=True)
        q = [0.0, -0.2, 0.0, -2.2, 0.0, 2.0 + STALE_TILT, 0.785]
        for j, v in zip(sim_world.ARM_JOINTS, q):
            p.resetJointState(robot, j, v)
        fingers = sim_world.FINGER_JOINTS
        for j in fingers:
            p.resetJointState(robot, j, panda.GRIPPER_MAX_WIDTH / 2)
            p.changeDynamics(robot, j, lateralFriction=STALE_FRICTION)
        sim_world.couple_fingers(p, robot)
        forces = sim_world.ARM_FORCES.tolist()
        p.setJointMotorControlArray(robot, sim_world.ARM_JOINTS, pb.POSITION_CONTROL,
                                    targetPositions=q, forces=forces)

        def fingers_to(width, steps):
            for j in fingers:
                p.setJointMotorControl2(robot, j, pb.POSITION_CONTROL, targetPosition=width / 2,
                                        force=20.0, maxVelocity=0.05)
            for _ in range(steps):
                p.stepSimulation()

        tcp = p.getLinkState(robot, p.getNumJoints(robot) - 1)  # the grasp target frame
        box = p.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.025] * 3)
        block = p.createMultiBody(0.1, box, -1, basePosition=tcp[4], baseOrientation=tcp[5])
        p.changeDynamics(block, -1, lateralFriction=STALE_FRICTION)
        fingers_to(panda.GRIPPER_MAX_WIDTH, 60)
        fingers_to(0.0, 240)  # squeezed, no gravity yet: it cannot drop before it is held
        p.setGravity(0, 0, -9.81)
        for _ in range(120):
            p.stepSimulation()
        for i in range(720):  # half a turn about the base in 3 s
            p.setJointMotorControl2(robot, 0, pb.POSITION_CONTROL,
                                    targetPosition=math.pi * (i + 1) / 720, force=forces[0])
            p.stepSimulation()
        for _ in range(120):
            p.stepSimulation()
        if forget:
            sim_world.forget_contacts(p, robot, fingers, [block])
        fingers_to(panda.GRIPPER_MAX_WIDTH, 480)
        return float(p.getJointState(robot, fingers[0])[0])
    finally:
        p.disconnect()


def test_fingers_let_go_of_a_block_turned_half_round_with_them():
    """Bullet keeps a grasp's deepest contact point with its old normal (bullet3#1739): after a
    half turn it holds the opening fingers 1-2 mm off the block. The scene shows the fault
    (so the test means something) and that forgetting the pair's contacts clears it."""
    stuck = _held_block_turned_half_round(forget=False)
    assert stuck < panda.GRIPPER_MAX_WIDTH / 2 - 0.01, f"the fault did not show: {stuck:.4f} m"
    opened = _held_block_turned_half_round(forget=True)
    assert opened > panda.GRIPPER_MAX_WIDTH / 2 - OPEN_ATOL, f"fingers stopped at {opened:.4f} m"


def test_a_gripper_command_is_done_when_the_fingers_are_still_or_both_grip_at_the_force():
    """Still fingers are done; moving ones are done only when both push at the commanded
    force (a turntable block squeezed while the disk turns rocks them); one finger pushing a
    block along (the other not yet on it) or a zero force is not a grip."""
    from app.backends.sim.robot import GRIPPER_GRIP_FRACTION, GRIPPER_SETTLE_SPEED, fingers_done

    def st(v, f):  # PyBullet's (position, velocity, reactions, applied force)
        return (0.025, v, (0.0,) * 6, f)

    slow, fast = 0.9 * GRIPPER_SETTLE_SPEED, 3 * GRIPPER_SETTLE_SPEED
    at, under = -GRIPPER_GRIP_FRACTION * 20.0, -0.9 * GRIPPER_GRIP_FRACTION * 20.0
    assert fingers_done([st(slow, 0.0), st(-slow, 0.0)], 20.0)
    assert not fingers_done([st(slow, 0.0), st(-fast, 0.0)], 20.0)
    assert fingers_done([st(fast, at), st(-fast, -20.0)], 20.0)
    assert not fingers_done([st(fast, at), st(-fast, under)], 20.0)
    assert not fingers_done([st(fast, -20.0), st(fast, -0.5)], 20.0)
    assert not fingers_done([st(fast, 0.0), st(fast, 0.0)], 0.0)
    # the bounds themselves: fingers at the settle speed are still, a grip at the fraction is
    edge = GRIPPER_SETTLE_SPEED
    assert fingers_done([st(edge, 0.0), st(-edge, 0.0)], 20.0)
    assert not fingers_done([st(edge, 0.0), st(-edge * (1 + 1e-9), 0.0)], 20.0)
    assert not fingers_done([st(-fast, 0.0), st(edge, 0.0)], 20.0)


def test_a_grip_at_a_force_under_one_newton_is_done_too():
    """Any force above zero makes a grip: moving fingers both pushing at a commanded 0.5 N (the
    course's clamp allows down to 0.01 N) are done, and at under the grip fraction of it not."""
    from app.backends.sim.robot import GRIPPER_GRIP_FRACTION, GRIPPER_SETTLE_SPEED, fingers_done

    def st(v, f):  # PyBullet's (position, velocity, reactions, applied force)
        return (0.025, v, (0.0,) * 6, f)

    fast, force = 3 * GRIPPER_SETTLE_SPEED, 0.5
    at, under = -GRIPPER_GRIP_FRACTION * force, -0.9 * GRIPPER_GRIP_FRACTION * force
    assert fingers_done([st(fast, at), st(-fast, -force)], force)
    assert not fingers_done([st(fast, at), st(-fast, under)], force)


TURNTABLE_CLOSE_S = 0.36  # [s] travel from open to the block at gripper speed, plus settling
TURNTABLE_CLOSE_TILT = 1.0  # [deg] a block squeezed for no longer stays upright


def test_a_close_on_a_turning_turntable_block_ends_when_the_fingers_grip():
    """The tower's 40-degree grasp of a block on the turning disk: the close returns as soon
    as both fingers grip (the block, held while the disk turns under it, rocks them: waiting
    for still fingers took 0.58 s here and let the block tilt 2.2 degrees in the grasp)."""
    from app.perception.rotations import up_axis
    from app.backends.sim import SimRobot, SimWorld
    from motion import trajectory
    from states.strategies.tower import TowerStrategy

    s = _settings(seed=0)
    with SimWorld(s, opponent=False) as w:
        robot = SimRobot(w)
        strategy = TowerStrategy(s)
        strategy.roll = math.radians(40.0)
        T_world_base = layout.T_world_base(w.arena, "blue")
        name, a, r = "cube9_dynamic", math.radians(60.0), w.arena.dynamic_radius

        def on_ring(angle):
            T = np.eye(4)
            T[:3, :3] = layout.rpy_matrix(0, 0, angle + 0.3)
            T[:3, 3] = (r * math.cos(angle), r * math.sin(angle),
                        w.arena.turntable_height + w.arena.block_size / 2)
            return T

        w.place_block(name, on_ring(a + math.pi))  # out of the way while the arm moves
        T_grasp = strategy._dynamic_grasps(np.linalg.inv(T_world_base) @ on_ring(a))[0]
        q0 = robot.joint_state().q
        move = trajectory.plan_joint(q0, kinematics.inverse(T_grasp, q0),
                                     trajectory.Limits.scaled(1, 1, 1), 1 / 1000)
        assert robot.execute(move, deadline=robot.time() + 10.0).ok
        robot.wait(0.3)
        w.place_block(name, on_ring(a))  # between the open fingers, turning with the disk
        t0 = robot.time()
        held = robot.gripper(0.0, 20.0, deadline=t0 + 5.0)
        assert 0.045 < held.width < 0.055, held
        assert robot.time() - t0 <= TURNTABLE_CLOSE_S
        tilt = up_axis(w.block_pose(name)[:3, :3])[2]
        assert math.degrees(tilt) < TURNTABLE_CLOSE_TILT


def test_every_gripper_command_forgets_the_fingers_contacts_first():
    """SimRobot.gripper (both backends' fingers: franka-sim drives it too) clears the fingers'
    cached contacts with the blocks they touch before it moves them; recorded, not stubbed:
    the real method runs."""
    from app.backends.sim import SimRobot, SimWorld

    with SimWorld(_settings(seed=0), opponent=False) as w:
        robot = SimRobot(w)
        calls = []
        real = w.forget_finger_contacts
        w.forget_finger_contacts = lambda body: (calls.append(body), real(body))
        robot.gripper(0.0, 20.0, deadline=robot.time() + 2.0)
        robot.gripper(panda.GRIPPER_MAX_WIDTH, 20.0, deadline=robot.time() + 2.0)
        assert calls == [robot.body, robot.body]
