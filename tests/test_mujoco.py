"""The MuJoCo backend (`--backend mujoco`): the arena's geometry from the seed, a settled tower,
a grasp that holds, a frame whose tags the detector reads, the referee, and one match.

Without the `[mujoco]` extra these skip, but for the one line the command line prints then."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose

import cv2

from app import tags
from app.backends.sim import camera, layout
from motion import kinematics, panda
from settings.model import Settings
from states.robot import Robot
from tests.test_sim import STATIC_BLUE, DYNAMIC, _min_jerk, _top_down

SETTLE_DROP = 3e-4  # [m] a block's fall from layout's SETTLE_GAP onto its soft surface, at most
POSE_ATOL = 1e-9  # [m], [1] static block poses vs layout.arena_blocks before any step
TURN_ATOL = 1e-3  # [rad] turntable angle vs speed x time
TOWER_CREEP = 0.002  # [m] 12-block tower movement over 10 s
SETTLE_S = 0.5  # [s] physics after a hand-built scene before scoring
SLIP_ATOL = 0.001  # [m] held block movement in the gripper frame while carried
PLACE_ATOL = 0.003  # [m] placed block centre vs target
CORNER_MEAN_PX = 0.3  # [px] mean offset of detected tag corners from the pinhole projection
CORNER_MAX_PX = 2.0  # [px]


def _mujoco():
    """MuJoCo, or a skip without the extra (offscreen rendering chosen before its import)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    return pytest.importorskip("mujoco")


def test_without_the_extra_the_command_line_says_what_to_install():
    """Without MuJoCo, `--backend mujoco` prints one line naming the extra and exits 2."""
    code = ("import sys; sys.modules['mujoco'] = None; from app.cli import main; "
            "sys.argv = ['app', '--backend', 'mujoco']; sys.exit(main())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2, out
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install -e '.[mujoco]'" in lines[0], out.stderr


def _settings(seed: int = 0) -> Settings:
    s = Settings(seed=seed, backend="mujoco")
    s.sim.charge_compute = False
    return s


@pytest.fixture(scope="module")
def world():
    _mujoco()
    from app.backends.mj.world import MjWorld

    with MjWorld(_settings(seed=3)) as w:
        yield w


def test_the_arena_stands_where_design_section_one_puts_it(world):
    """Platforms, turntable and robot bases at DESIGN's places; the URDF's frames are the
    kinematics' (checked at start-up)."""
    m, a = world.model, world.arena
    for team in layout.TEAMS:
        for kind, xy in (("static", layout.static_platform_xy(a, team)),
                         ("goal", layout.goal_platform_xy(a, team))):
            g = m.geom(f"{team}_{kind}_platform")
            assert_allclose(world.data.geom_xpos[g.id][:2], xy, atol=1e-12, err_msg=g.name)
            assert_allclose(2 * m.geom_size[g.id], (a.platform_size, a.platform_size,
                                                     a.platform_height), atol=1e-12)
        base = world.link_pose(team, -1)[:3, 3]
        assert_allclose(base, (*layout.base_xy(a, team), 0.0), atol=1e-12, err_msg=team)
    disk = m.geom("turntable").id
    top = world.data.geom_xpos[disk][2] + m.geom_size[disk][1]
    assert_allclose([m.geom_size[disk][0], top], [a.turntable_radius, a.turntable_height],
                    atol=1e-12)


def test_blocks_start_as_the_seed_lays_them_out():
    """Before any step every block is at layout.arena_blocks' pose; after set-up the static
    ones have only settled onto their platforms."""
    mujoco = _mujoco()
    from app.backends.mj import model as mjmodel
    from app.backends.sim.realism import WorldRealism

    s = _settings(seed=5)
    m, _ = mjmodel.build(s, WorldRealism.draw(s))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    for spec in layout.arena_blocks(s.arena, s.seed):
        b = m.body(spec.name).id
        assert_allclose(d.xpos[b], spec.T_world_block[:3, 3], atol=POSE_ATOL, err_msg=spec.name)
        assert_allclose(d.xmat[b].reshape(3, 3), spec.T_world_block[:3, :3], atol=POSE_ATOL,
                        err_msg=spec.name)


def test_the_turntable_turns_at_the_arena_speed_and_carries_its_blocks(world):
    """The disk turns at arena.turntable_speed; a dynamic block rides it on its circle."""
    a0, p0 = world.turntable_angle(), world.block_pose("cube9_dynamic")[:3, 3]
    seconds = 2.0
    world.step(int(seconds / world.dt))
    turned = world.turntable_angle() - a0
    assert abs(turned - world.arena.turntable_speed * seconds) < TURN_ATOL, turned
    p1 = world.block_pose("cube9_dynamic")[:3, 3]
    c, s = math.cos(turned), math.sin(turned)
    expected = np.array([c * p0[0] - s * p0[1], s * p0[0] + c * p0[1], p0[2]])
    assert np.linalg.norm(p1 - expected) < SETTLE_DROP + 1e-3, (p1, expected)


def _stack(world, names, team="blue"):
    """Teleport blocks into an aligned tower (START_OVERLAP into each other); park the rest."""
    from app.backends.mj import params

    a = world.arena
    x, y = layout.goal_platform_xy(a, team)
    parked = [n for n in world.blocks if n not in names]
    for i, n in enumerate(parked):
        T = np.eye(4)
        T[:3, 3] = (-0.6 + 0.08 * (i % 4), -0.5 + 0.08 * (i // 4), a.block_size / 2)
        world.place_block(n, T)
    for k, n in enumerate(names):
        T = np.eye(4)
        T[:3, 3] = (x, y, a.platform_height + a.block_size * (k + 0.5)
                    - params.START_OVERLAP * (k + 1))
        world.place_block(n, T)
    world.step(int(SETTLE_S / world.dt))


def test_referee_scores_a_built_tower_and_nothing_elsewhere(world):
    """4 static + 4 dynamic = 28,000; blue's tower scores nothing for red; the table 0."""
    from app.backends.mj.referee import score

    _stack(world, STATIC_BLUE + DYNAMIC[:4])
    s = score(world, "blue")
    assert s.total == 28000 and s.stacked == {"static": 4, "dynamic": 4}, s
    assert score(world, "red").total == 0, "blue's tower scored for red"
    _stack(world, [])
    assert score(world, "blue").total == 0, "blocks on the table scored"


def test_a_twelve_block_tower_stands(world):
    """A 12-block tower on the goal platform moves under 2 mm in 10 s and scores 68,000."""
    from app.backends.mj.referee import score

    _stack(world, STATIC_BLUE + DYNAMIC)
    before = world.block_poses()
    world.step(int(10.0 / world.dt))
    after = world.block_poses()
    creep = max(np.linalg.norm(after[n][:3, 3] - before[n][:3, 3]) for n in STATIC_BLUE + DYNAMIC)
    assert creep < TOWER_CREEP, f"tower crept {creep * 1000:.2f} mm"
    assert score(world, "blue").total == 68000


def test_a_rendered_frame_shows_tags_where_the_pinhole_model_puts_them():
    """Tag corners detected in a wrist frame land where K and T_base_camera project them."""
    from app.backends.mj.robot import MjRobot
    from app.backends.mj.world import MjWorld

    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(tags.aruco_dictionary(), params)
    _mujoco()
    names = ["cube0_static", "cube1_static", "cube9_dynamic"]
    with MjWorld(_settings(seed=1), opponent=False) as w:
        robot = MjRobot(w)
        assert isinstance(robot, Robot)
        T_world_base = layout.T_world_base(w.arena, "blue")
        T_cam = T_world_base @ robot.T_base_camera()
        for i, name in enumerate(names):
            T = np.eye(4)  # on the table under the camera, +z face up
            T[:3, :3] = layout.rpy_matrix(0, 0, 0.4 * i)
            T[:3, 3] = T_cam[:3, 3] + T_cam[:3, :3] @ [0.08 * (i - 1), 0.04 * (i - 1), 0]
            T[2, 3] = w.arena.block_size / 2
            w.place_block(name, T)
        robot.wait(0.2)
        frame = robot.camera()
        robot.renderer.close()
    assert frame.image.shape == (448, 800, 3)
    corners, ids, _ = det.detectMarkers(cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY))
    found = {} if ids is None else dict(zip(ids.ravel().tolist(), corners))
    s = w.arena.tag_size / 2
    square = np.array([[-s, s, 0, 1], [s, s, 0, 1], [s, -s, 0, 1], [-s, -s, 0, 1]], float)
    offsets = []
    for name in names:
        tag = tags.tag_id(w.blocks[name].block, 0)
        assert tag in found, f"tag {tag} of {name} not detected; found {sorted(found)}"
        T_world_tag = w.block_pose(name) @ tags.T_block_tag(0, w.arena.block_size)
        uv = camera.project(frame.K, T_world_base @ frame.T_base_camera,
                            (T_world_tag @ square.T).T[:, :3])
        offsets.append(found[tag][0] - uv)
    offsets = np.concatenate(offsets)
    assert np.all(np.abs(offsets.mean(axis=0)) < CORNER_MEAN_PX), offsets.mean(axis=0)
    assert np.abs(offsets).max() < CORNER_MAX_PX, offsets


def test_frames_rendered_in_controller_threads_close_from_the_main_thread(world):
    """Head to head each robot renders in its own thread; the session closes them all after."""
    import threading

    from app.backends.mj.camera import MjRenderer

    T = layout.T_world_base(world.arena, "blue") @ kinematics.forward(panda.Q_NEUTRAL) \
        @ panda.T_EE_CAMERA
    renderers = [MjRenderer(world, team, 160, 90, 78.0) for team in layout.TEAMS]
    images = []
    for r in renderers:
        t = threading.Thread(target=lambda r=r: images.append(r.render(T)))
        t.start()
        t.join()
    for r in renderers:
        r.close()
    assert [im.shape for im in images] == [(90, 160, 3)] * 2


def test_a_grasp_holds_while_carried_and_the_block_lands_on_the_goal():
    """IK + min-jerk moves pick a static block, carry it without slipping and place it on the
    goal platform within 3 mm, with no safety breach."""
    _mujoco()
    from app.backends.mj.referee import score
    from app.backends.mj.robot import MjRobot
    from app.backends.mj.world import MjWorld

    with MjWorld(_settings(seed=2), opponent=False) as w:
        robot = MjRobot(w)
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
        assert min(held.forces) > 0.9 * 20.0, held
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
        assert score(w, "blue").total == 250


def test_the_monitor_counts_a_finger_on_the_table_platform_and_refuses_limits(world):
    """A commanded configuration past a joint limit is refused and counted; pressing the open
    hand onto a platform counts a floor breach and a contact."""
    from app.backends.mj.monitor import MjSafetyMonitor

    mon = MjSafetyMonitor(world, "blue", 0.195)
    q = panda.Q_NEUTRAL.copy()
    q[0] = panda.Q_MAX[0] + 0.1
    assert not mon.check_command(q, 0.0) and mon.counts["joint_limit"] == 1
    world.set_arm("blue", panda.Q_NEUTRAL)
    world.step(10)
    mon.check_state(0.0)
    assert mon.violations == 1, mon.report()
    x, y = world.arena.static_platform_xy
    p = np.array([x, y, world.arena.platform_height - 0.01])  # fingertips into the platform
    world.set_arm("blue", kinematics.inverse(_top_down(p), panda.Q_NEUTRAL))
    mon.check_state(0.1)
    assert mon.counts["floor"] >= 1, mon.report()
    assert mon.counts["contact"] >= 1, mon.report()
    world.set_arm("blue", panda.Q_NEUTRAL)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_match_runs_to_its_end_on_mujoco(tmp_path):
    """`python -m app --backend mujoco` plays a short match to its end and scores blocks."""
    _mujoco()
    report = tmp_path / "run.json"
    out = subprocess.run([sys.executable, "-m", "app", "--backend", "mujoco", "--team", "blue",
                          "--seed", "0", "--duration", "90", "--set", "sim.charge_compute=false",
                          "--report", str(report)],
                         capture_output=True, text=True, timeout=850)
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads(report.read_text())
    assert r["backend"] == "mujoco" and r["safety"]["violations"] == 0, r["safety"]
    assert r["score"] > 0, r["stacked"]
