"""Realism (DESIGN 6): the settings and profiles, the draws, and each effect where it happens."""

from __future__ import annotations

import ast
import math
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose

from app import tags
from app.backends.sim import assets, imaging, layout
from app.backends.sim.realism import RobotRealism, WorldRealism, true_camera_mount
from motion import kinematics, panda
from settings import SettingsError, load_settings
from settings.model import Settings
from settings.realism import EFFECT_FIELDS, HARDWARE, HARDWARE_CAMERA_TRANSLATION, RealismSettings
from test_sim import _top_down

NO_ENV: dict[str, str] = {}
ROOT = Path(__file__).resolve().parents[1]
SHIFT_ATOL = 0.0015  # [m] detected shift vs the camera error's prediction
LAG_RTOL = 0.15  # [1] measured turntable lag vs speed x latency
SMALL = {"camera_width": 400, "camera_height": 224}  # [px] cheaper frames where size is moot
CHARGE_SLEEP_S = 0.1  # [s]
FLOW_ATOL = 0.05  # [px]


def _settings(seed: int = 0, sim: dict | None = None, **realism) -> Settings:
    s = Settings(seed=seed, realism=realism)
    s.sim.charge_compute = False
    for k, v in (sim or {}).items():
        setattr(s.sim, k, v)
    return s


# -- settings and profiles ---------------------------------------------------------------------


def test_nominal_is_the_default_and_every_effect_is_off():
    """With no sources the realism group is nominal: no error, no noise, ample motor, factor 1."""
    r = load_settings(env=NO_ENV).realism
    assert r == RealismSettings() and r.profile == "nominal"
    assert r.camera_translation_error == (0, 0, 0) and r.camera_rotation_error_deg == (0, 0, 0)
    assert r.turntable_speed_range is None and r.turntable_max_torque is None
    assert (r.image_noise_sigma, r.frame_latency_s, r.frame_drop_rate, r.false_tag_rate) == (0,) * 4
    assert (r.compute_factor, r.finger_friction, r.motion_blur) == (1.0, 1.0, False)


@pytest.mark.parametrize("team", ["red", "blue"])
def test_hardware_profile_fills_every_field_with_the_teams_camera(team):
    """--profile hardware sets the issue's values; the camera error is the team's calibration."""
    r = load_settings(env=NO_ENV, cli={"profile": "hardware", "team": team}).realism
    for name, value in HARDWARE.items():
        assert getattr(r, name) == pytest.approx(value), name
    assert_allclose(r.camera_translation_error, HARDWARE_CAMERA_TRANSLATION[team], atol=1e-9)
    expected = {"red": (-0.020, 0.0014, 0.0078), "blue": (0.010, -0.015, -0.0084)}[team]
    assert_allclose(r.camera_translation_error, expected, atol=1e-4, err_msg=team)


def test_an_explicit_field_from_any_source_wins_over_the_profile(tmp_path):
    """A field given in TOML, APP_REALISM__* or --set keeps its value under a profile."""
    cfg = tmp_path / "r.toml"
    cfg.write_text("[realism]\nimage_noise_sigma = 1.5\n", encoding="utf-8")
    s = load_settings(cfg, ["realism.frame_drop_rate=0.1"],
                      env={"APP_REALISM__COMPUTE_FACTOR": "2"}, cli={"profile": "hardware"})
    assert (s.realism.image_noise_sigma, s.realism.frame_drop_rate) == (1.5, 0.1)
    assert s.realism.compute_factor == 2.0
    assert s.realism.frame_latency_s == HARDWARE["frame_latency_s"], "the rest from the profile"
    nominal = load_settings(overrides=["realism.frame_latency_s=0.03"], env=NO_ENV)
    assert nominal.realism.frame_latency_s == 0.03 and nominal.realism.image_noise_sigma == 0
    again = Settings.model_validate_json(s.model_dump_json())
    assert again == s, "a dumped settings file holds the filled values"


@pytest.mark.parametrize("override, fragment", [
    ("realism.frame_drop_rate=0.9", "realism.frame_drop_rate = 0.9: must be >= 0 and <= 0.5 [1]"),
    ("realism.profile=lab", "realism.profile = 'lab': allowed 'nominal', 'hardware'"),
    ("realism.camera_translation_error=[0.1, 0, 0]", "each >= -0.05 and <= 0.05 [m]"),
    ("realism.turntable_max_torque=0", "realism.turntable_max_torque = 0: must be > 0 and <= 1000"),
    ("realism.turntable_speed_range=[0.06, 0.05]", "min must not exceed max"),
    ("realism.blur=true", "unknown key 'realism.blur'"),
])
def test_bad_realism_values_are_one_line_errors_naming_the_field(override, fragment):
    with pytest.raises(SettingsError) as caught:
        load_settings(overrides=[override], env=NO_ENV)
    msg = str(caught.value)
    assert "\n" not in msg and fragment in msg, msg


def test_profile_option_on_match_and_eval(capsys):
    """`--profile` is an option of a match and of eval; a bad one exits 2 with one line."""
    from app.cli import build_parser, main

    args = build_parser().parse_args(["--profile", "hardware"])
    assert args.profile == "hardware"
    args = build_parser().parse_args(["eval", "--seeds", "0:2", "--out", "x.json",
                                      "--profile", "hardware", "--ablate"])
    assert args.profile == "hardware" and args.ablate
    with pytest.raises(SystemExit) as caught:
        main(["--profile", "lab"])
    assert caught.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err and "nominal" in err


# -- draws ---------------------------------------------------------------------------------------


def _hardware(seed: int, team: str = "blue") -> Settings:
    return load_settings(env=NO_ENV, cli={"profile": "hardware", "seed": seed, "team": team})


def _drawn(s: Settings) -> dict:
    w, r = WorldRealism.draw(s), RobotRealism.draw(s, s.team)
    return {"dz": w.surface_dz, "tags": w.tag_errors, "speed": w.turntable_speed,
            "wobble": w.wobble, "joints": r.joint_offsets.tolist(),
            "fingers": r.fingers.random(3).tolist(), "drops": r.drops.random(3).tolist()}


def test_draws_repeat_for_a_seed_and_differ_across_seeds():
    """The same seed and settings give the same draws; another seed gives others."""
    a, b, c = _drawn(_hardware(3)), _drawn(_hardware(3)), _drawn(_hardware(4))
    assert a == b
    for key in a:
        assert a[key] != c[key], key
    w = WorldRealism.draw(_hardware(3))
    lo, hi = HARDWARE["turntable_speed_range"]
    assert lo <= w.turntable_speed <= hi
    assert max(abs(v) for v in w.surface_dz.values()) <= HARDWARE["platform_height_error"]
    assert len(w.tag_errors) == 16 * tags.FACES


def test_one_effect_does_not_change_another_effects_draws():
    """Each effect draws from its own stream: adding tag errors leaves the platform draws."""
    only = WorldRealism.draw(_settings(3, platform_height_error=0.003))
    both = WorldRealism.draw(_settings(3, platform_height_error=0.003, tag_mount_error_mm=1.0))
    assert only.surface_dz == both.surface_dz and not only.tag_errors and both.tag_errors


def test_nominal_draws_nothing():
    """Nominal: flat surfaces, perfect tags, the configured speed, the ample motor, no offsets."""
    s = _settings(7)
    w, r = WorldRealism.draw(s), RobotRealism.draw(s, "blue")
    assert set(w.surface_dz.values()) == {0.0} and w.tag_errors == {} and w.wobble is None
    assert w.turntable_speed == s.arena.turntable_speed and w.turntable_force == 500.0
    assert np.all(r.joint_offsets == 0) and np.array_equal(r.T_ee_camera_true, panda.T_EE_CAMERA)
    assert r.finger_reading((0.01, 0.02)) == (0.01, 0.02) and not r.drop_frame()


def test_true_camera_mount_applies_translation_and_rotation_in_the_tcp_frame():
    """The true mount is the nominal one turned about the TCP axes and shifted in TCP terms."""
    r = RealismSettings(camera_translation_error=(0.01, -0.02, 0.003),
                        camera_rotation_error_deg=(0.0, 0.0, 8.0))
    T = true_camera_mount(r)
    assert_allclose(T[:3, 3], panda.T_EE_CAMERA[:3, 3] + (0.01, -0.02, 0.003), atol=1e-12)
    c, s = math.cos(math.radians(8.0)), math.sin(math.radians(8.0))
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    assert_allclose(T[:3, :3], Rz @ panda.T_EE_CAMERA[:3, :3], atol=1e-12)
    x = true_camera_mount(RealismSettings(camera_rotation_error_deg=(5.0, 0.0, 0.0)))
    c, s = math.cos(math.radians(5.0)), math.sin(math.radians(5.0))
    Rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    assert_allclose(x[:3, :3], Rx @ panda.T_EE_CAMERA[:3, :3], atol=1e-12)


def test_a_camera_error_spread_draws_a_mount_per_seed_within_it():
    """With camera_error_spread each seed draws its own mount error within +/- the spread per
    axis, on top of the fixed one; the same seed draws it again; no spread draws nothing."""
    from app.backends.sim.realism import RobotRealism

    def drawn(seed: int, team: str = "blue", **realism) -> RobotRealism:
        return RobotRealism.draw(_settings(seed, **realism), team)

    spread = {"camera_error_spread": (0.025, 2.0), "camera_translation_error": (0.01, 0, 0)}
    errors = []
    for seed in range(40):
        r = drawn(seed, **spread)
        t = np.subtract(r.settings.camera_translation_error, (0.01, 0, 0))
        a = np.asarray(r.settings.camera_rotation_error_deg)
        assert np.all(np.abs(t) <= 0.025) and np.all(np.abs(a) <= 2.0), (seed, t, a)
        assert_allclose(r.T_ee_camera_true, true_camera_mount(r.settings), atol=0)
        assert r.report()["camera_translation_error_m"] == list(r.settings.camera_translation_error)
        errors.append(np.concatenate([t, a]))
    errors = np.array(errors)
    assert np.all(errors[:, :3].std(axis=0) > 0.01), "spread over the whole range, per axis"
    assert np.all(np.abs(errors[:, :3]).max(axis=0) > 0.02)
    again = drawn(7, **spread)
    assert (again.settings.camera_translation_error
            == drawn(7, **spread).settings.camera_translation_error)
    assert drawn(7, "red", **spread).settings.camera_translation_error != \
        again.settings.camera_translation_error, "each robot its own mount"
    plain = drawn(7, camera_translation_error=(0.01, 0, 0))
    assert plain.settings.camera_translation_error == (0.01, 0.0, 0.0)


# -- image effects (pure) -------------------------------------------------------------------------


def test_printed_tag_errors_move_and_turn_the_tag_on_its_face():
    """A tag printed (dx, dy) off and turned dtheta is detected that far off and turned so."""
    face = tags.face_image(7, 20)
    P, size = face.shape[0], 0.05
    det = cv2.aruco.ArucoDetector(tags.aruco_dictionary())

    def centre_angle(img):
        canvas = np.full((P + 80, P + 80), 255, np.uint8)
        canvas[40:40 + P, 40:40 + P] = img
        corners, ids, _ = det.detectMarkers(canvas)
        assert ids is not None and ids.ravel().tolist() == [7]
        c = corners[0][0]
        top = c[1] - c[0]  # top-left -> top-right: the tag's +x in the image
        return c.mean(axis=0), math.atan2(-top[1], top[0])  # image y is down

    c0, a0 = centre_angle(face)
    dx, dy, th = 0.002, -0.001, math.radians(3.0)
    c1, a1 = centre_angle(assets.mounted(face, dx, dy, th, size))
    px = P / size
    assert_allclose(c1 - c0, (dx * px, -dy * px), atol=0.6)
    assert a1 - a0 == pytest.approx(th, abs=math.radians(0.5))


def test_noise_has_the_configured_sigma():
    rng = np.random.default_rng(0)
    img = np.full((200, 300, 3), 128, np.uint8)
    noisy = imaging.add_noise(img, 3.0, rng).astype(float)
    assert noisy.std() == pytest.approx(3.0, rel=0.05) and abs(noisy.mean() - 128) < 0.1
    assert imaging.add_noise(img, 0.0, rng) is img


def test_a_spurious_tag_is_a_valid_block_tag_the_detector_finds():
    """Each pasted tag decodes as the id it claims, one of the arena's 96 block tags."""
    rng = np.random.default_rng(1)
    det = cv2.aruco.ArucoDetector(tags.aruco_dictionary())
    found = 0
    for _ in range(40):
        img, tag = imaging.paste_false_tag(np.full((224, 400, 3), 90, np.uint8), rng)
        assert 0 <= tag < 16 * tags.FACES
        _, ids, _ = det.detectMarkers(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY))
        found += ids is not None and ids.ravel().tolist() == [tag]
    assert found >= 38, found


def test_flow_of_a_translating_camera_and_no_flow_when_still():
    """A camera moving along its x at v sees a point at depth z flow -f v T / z; still: none."""
    K = np.array([[500.0, 0, 200], [0, 500.0, 100], [0, 0, 1]])
    depth = np.full((200, 400), 0.5)
    T = np.eye(4)
    zero = np.zeros((200, 400, 3))
    flow = imaging.flow_field(depth, K, T, zero, (np.array([0.1, 0, 0]), np.zeros(3)), 0.02)
    assert_allclose(flow[100, 200], (-500 * 0.1 * 0.02 / 0.5, 0.0), atol=FLOW_ATOL)
    still = imaging.flow_field(depth, K, T, zero, (np.zeros(3), np.zeros(3)), 0.02)
    img = np.random.default_rng(0).integers(0, 255, (200, 400, 3), dtype=np.uint8)
    assert imaging.blur(img, still) is img
    blurred = imaging.blur(img, flow)
    assert blurred.std() < img.std(), "a 2 px streak averages neighbouring pixels"


# -- effects in the simulator ---------------------------------------------------------------------


def _hold(world, body, q) -> None:
    """Test set-up: put the arm at q and hold it there."""
    from app.backends.sim.world import ARM_FORCES, ARM_JOINTS

    for j, v in zip(ARM_JOINTS, q):
        world.p.resetJointState(body, j, float(v))
    world.p.setJointMotorControlArray(body, ARM_JOINTS, 2, targetPositions=list(map(float, q)),
                                      forces=ARM_FORCES.tolist())  # 2: POSITION_CONTROL


def _block_under_camera(world, robot, name: str) -> None:
    T_cam = layout.T_world_base(world.arena, "blue") @ robot.T_base_camera()
    T = np.eye(4)
    T[:3, 3] = T_cam[:3, 3] + T_cam[:3, :3] @ [0.03, 0.02, 0]
    T[2, 3] = world.arena.block_size / 2
    world.place_block(name, T)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_camera_mount_error_shifts_a_detected_block_by_the_error():
    """With the true camera off by d in the TCP frame, a block is detected -R d away."""
    from app.perception import Perception
    from app.backends.sim import SimRobot, SimWorld

    d = np.array([0.012, -0.008, 0.0])
    found = {}
    for label, err in (("nominal", (0.0, 0.0, 0.0)), ("shifted", tuple(d))):
        with SimWorld(_settings(1, camera_translation_error=err), opponent=False) as w:
            robot = SimRobot(w)
            _block_under_camera(w, robot, "cube0_static")
            robot.wait(0.3)
            frame = robot.camera()
            est = {e.block: e for e in Perception(w.arena, "blue").estimate(frame)}
            assert 0 in est, f"{label}: block 0 not detected"
            found[label] = est[0].T_base_block[:3, 3]
            R_base_tcp = kinematics.forward(robot.joint_state().q)[:3, :3]
    assert_allclose(found["shifted"] - found["nominal"], -R_base_tcp @ d, atol=SHIFT_ATOL)


def _over_turntable(world, robot, height: float) -> np.ndarray:
    """Test set-up: the arm top-down `height` above a turntable block's top, the block (cube8)
    placed under the TCP; returns that TCP position (base frame)."""
    a = world.arena
    p = np.array([0.0, -(a.base_world_y - a.dynamic_radius), a.turntable_height + a.block_size])
    q = kinematics.inverse(_top_down(p + (0, 0, height)), panda.Q_NEUTRAL)
    _hold(world, robot.body, q)
    T = np.eye(4)
    T[:3, 3] = layout.T_world_base(a, "blue")[:3, 3] + p - (0, 0, a.block_size / 2)
    world.place_block("cube8_dynamic", T)
    robot.wait(0.5)
    return p


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_latency_delays_a_turntable_blocks_detected_angle_by_speed_times_latency():
    """A frame delivered `latency` late shows the block where it was: lag = speed x latency
    behind the block now. It is stamped with its capture time (as a camera driver stamps its
    images), so a prediction from its stamp to now is a prediction over the latency."""
    from app.perception import Perception
    from app.backends.sim import SimRobot, SimWorld

    latency = 0.4
    lag = {}
    for label, value in (("nominal", 0.0), ("late", latency)):
        with SimWorld(_settings(2, frame_latency_s=value), opponent=False) as w:
            robot = SimRobot(w)
            _over_turntable(w, robot, 0.15)
            t0 = robot.time()
            frame = robot.camera()
            assert robot.time() == pytest.approx(t0 + value, abs=w.dt), "delivered late"
            assert frame.t == pytest.approx(t0, abs=w.dt), "stamped at capture"
            est = {e.block: e for e in Perception(w.arena, "blue").estimate(frame)}
            assert 8 in est, f"{label}: the turntable block was not detected"
            p_seen = layout.T_world_base(w.arena, "blue") @ est[8].T_base_block[:, 3]
            p_true = w.block_pose("cube8_dynamic")[:, 3]  # now, the frame's delivery
            lag[label] = math.atan2(p_true[1], p_true[0]) - math.atan2(p_seen[1], p_seen[0])
            speed = w.arena.turntable_speed
            robot.frame_stamp = "delivery"  # sim.frame_stamp: a pipeline stamping on arrival
            t1 = robot.time()
            assert robot.camera().t == pytest.approx(t1 + value, abs=w.dt)
    assert lag["late"] - lag["nominal"] == pytest.approx(speed * latency, rel=LAG_RTOL)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_dropped_frame_is_the_previous_frame_with_its_old_timestamp():
    from app.backends.sim import SimRobot, SimWorld

    rate, n = 0.3, 40
    with SimWorld(_settings(3, sim=SMALL, frame_drop_rate=rate), opponent=False) as w:
        robot = SimRobot(w)
        last, drops = robot.camera(), 0
        for _ in range(n):
            robot.wait(0.05)
            frame = robot.camera()
            if frame.t == last.t:
                assert frame is last or np.array_equal(frame.image, last.image)
                drops += 1
            else:
                assert frame.t == pytest.approx(robot.time())
            last = frame
        assert drops == robot.realism.frames["dropped"]
        sigma = math.sqrt(rate * (1 - rate) * n)
        assert abs(drops - rate * n) < 4 * sigma, drops


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_spurious_tags_appear_at_the_configured_rate():
    """Over many frames, the share with a detected tag of a block that is not in view is the
    configured rate (within 4 sigma)."""
    from app.backends.sim import SimRobot, SimWorld

    rate, n = 0.25, 80
    det = cv2.aruco.ArucoDetector(tags.aruco_dictionary())
    spurious = 0
    with SimWorld(_settings(4, sim=SMALL, false_tag_rate=rate), opponent=False) as w:
        robot = SimRobot(w)
        T = _top_down((0.2, 0.0, 0.3))  # over bare table: no real tag in view
        _hold(w, robot.body, kinematics.inverse(T, panda.Q_NEUTRAL))
        robot.wait(0.2)
        for _ in range(n):
            pasted = robot.realism.frames["false_tags"]
            _, ids, _ = det.detectMarkers(cv2.cvtColor(robot.camera().image, cv2.COLOR_RGB2GRAY))
            seen = ids is not None and len(ids) > 0
            assert seen <= (robot.realism.frames["false_tags"] > pasted), "a tag with none pasted"
            spurious += seen
    sigma = math.sqrt(rate * (1 - rate) / n)
    assert abs(spurious / n - rate) < 4 * sigma, spurious


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_finger_pressing_a_turntable_block_slows_a_torque_limited_table():
    """Pressing the closed fingers down on a turntable block: the 2 N m motor slows to a crawl,
    the ample one keeps its speed."""
    from app.backends.sim import SimRobot, SimWorld

    speeds = {}
    for label, torque in (("ample", None), ("limited", 2.0)):
        with SimWorld(_settings(5, turntable_max_torque=torque), opponent=False) as w:
            robot = SimRobot(w)
            p = _over_turntable(w, robot, 0.03)
            robot.gripper(0.0, 20.0, deadline=robot.time() + 1.0)
            q0 = robot.joint_state().q
            q1 = kinematics.inverse(_top_down(p - (0, 0, 0.012)), q0)
            robot.execute(_line(q0, q1), deadline=robot.time() + 3.0)
            a0, t0 = w.turntable_angle(), robot.time()
            robot.wait(1.0)
            speeds[label] = (w.turntable_angle() - a0) / (robot.time() - t0)
            nominal = w.arena.turntable_speed
    assert speeds["ample"] == pytest.approx(nominal, rel=0.05), speeds
    assert speeds["limited"] < 0.5 * nominal, speeds


def _line(qa, qb, duration: float = 0.6, dt: float = 1 / 240):
    from motion.trajectory import Trajectory

    n = int(round(duration / dt)) + 1
    s = np.linspace(0.0, 1.0, n)
    p = 10 * s**3 - 15 * s**4 + 6 * s**5
    v = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
    a = (60 * s - 180 * s**2 + 120 * s**3) / duration**2
    d = qb - qa
    return Trajectory(duration / (n - 1), qa + np.outer(p, d), np.outer(v, d), np.outer(a, d))


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_turntable_speed_is_drawn_and_wobbles_and_platforms_move():
    """The disk turns at the drawn speed (not the setting), varying with the wobble; the
    platforms' tops and the blocks on them stand at the drawn heights; the referee measures
    altitude from the true goal surface."""
    from app.backends.sim import SimWorld, referee

    s = _settings(6, turntable_speed_range=(0.03, 0.03), platform_height_error=0.01)
    with SimWorld(s, opponent=False) as w:
        a0 = w.turntable_angle()
        w.step(int(2.0 / w.dt))
        assert (w.turntable_angle() - a0) / 2.0 == pytest.approx(0.03, rel=0.02)
        for team in ("blue", "red"):
            aabb = w.p.getAABB(w.goal_platform[team])
            dz = w.realism.surface_dz[f"{team}_goal_platform"]
            assert aabb[1][2] == pytest.approx(s.arena.platform_height + dz, abs=1e-3)
            assert w.goal_top[team] == pytest.approx(s.arena.platform_height + dz)
        dz = w.realism.surface_dz["blue_static_platform"]
        z = w.block_pose("cube0_static")[2, 3]
        assert z == pytest.approx(s.arena.platform_height + dz + s.arena.block_size / 2, abs=1e-3)
        T = np.eye(4)
        T[:2, 3] = layout.goal_platform_xy(w.arena, "blue")
        T[2, 3] = w.goal_top["blue"] + s.arena.block_size / 2 + 1e-4
        w.place_block("cube0_static", T)
        w.step(int(0.5 / w.dt))
        assert referee.score(w, "blue").total == 250
    s = _settings(6, turntable_speed_wobble=0.3)
    with SimWorld(s, opponent=False) as w:
        wob = w.realism.wobble
        rates = []
        for _ in range(6):
            a0 = w.turntable_angle()
            w.step(int(wob.period_s / 6 / w.dt))
            rates.append((w.turntable_angle() - a0) / (wob.period_s / 6))
        spread = (max(rates) - min(rates)) / s.arena.turntable_speed
        assert 0.2 < spread < 0.65, rates


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_joint_offsets_finger_noise_and_compute_factor():
    """Encoders read true + offset and commands are in their terms; finger readings scatter by
    the noise; compute time is charged times the factor."""
    from app.backends.sim import SimRobot, SimWorld
    from app.backends.sim.world import ARM_JOINTS

    s = _settings(7, joint_offset_sigma=0.01, finger_width_noise=0.001, compute_factor=2.0)
    with SimWorld(s, opponent=False) as w:
        robot = SimRobot(w)
        off = robot.realism.joint_offsets
        assert np.abs(off).max() > 0

        def true_q():
            return np.array([st[0] for st in w.p.getJointStates(robot.body, ARM_JOINTS)])

        assert_allclose(robot.joint_state().q - true_q(), off, atol=1e-12)
        q0 = robot.joint_state().q
        q1 = q0 + np.array([0.1, 0, 0, 0, 0, 0, 0])
        assert robot.execute(_line(q0, q1), deadline=robot.time() + 3.0).ok
        robot.wait(0.3)
        assert_allclose(true_q(), q1 - off, atol=2e-3, err_msg="the arm went where the "
                        "encoders say q1 is")
        widths = [robot.gripper_state().positions[0] for _ in range(200)]
        assert np.std(widths) == pytest.approx(0.001, rel=0.2)
        robot.charge_compute = True
        t0 = robot.time()
        time.sleep(CHARGE_SLEEP_S)
        assert robot.time() - t0 >= 2.0 * CHARGE_SLEEP_S - w.dt


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_nominal_camera_and_readings_are_the_ideal_ones():
    """Nominal: the frame is exactly the render from the FK camera pose at the true joints,
    readings are the simulator's own, the turntable runs at the setting: today's behaviour."""
    from app.backends.sim import SimRobot, SimWorld
    from app.backends.sim.world import ARM_JOINTS, FINGER_JOINTS

    with SimWorld(_settings(8, sim=SMALL), opponent=False) as w:
        robot = SimRobot(w)
        q = np.array([st[0] for st in w.p.getJointStates(robot.body, ARM_JOINTS)])
        t = robot.time()
        frame = robot.camera()
        T = kinematics.forward(q) @ panda.T_EE_CAMERA
        assert_allclose(frame.T_base_camera, T, atol=0)
        expected = robot.renderer.render(layout.T_world_base(w.arena, "blue") @ T)
        assert np.array_equal(frame.image, expected) and frame.t == t
        assert np.array_equal(robot.joint_state().q, q)
        fingers = tuple(float(st[0]) for st in w.p.getJointStates(robot.body, FINGER_JOINTS))
        assert robot.gripper_state().positions == fingers
        assert w.goal_top == {"blue": 0.2, "red": 0.2}
        assert robot.compute_factor == 1.0


# -- the controller never reads the world's truth -----------------------------------------------


def test_states_and_perception_never_read_realism():
    """No module of states/ or app/perception/ imports the realism modules or uses a
    `realism` attribute or key (the world's truth is for the simulator and the report)."""
    files = (sorted((ROOT / "states").rglob("*.py"))
             + sorted((ROOT / "app/perception").rglob("*.py")))
    assert len(files) > 10
    for path in files:
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            where = f"{path.relative_to(ROOT)}:{getattr(node, 'lineno', '?')}"
            if isinstance(node, ast.ImportFrom):
                assert "realism" not in (node.module or ""), where
                assert all("realism" not in a.name for a in node.names), where
            elif isinstance(node, ast.Import):
                assert all("realism" not in a.name for a in node.names), where
            elif isinstance(node, ast.Attribute):
                assert node.attr != "realism", where
            elif isinstance(node, ast.Constant) and isinstance(node.value, str):
                assert "realism" not in node.value.split(), where
            elif isinstance(node, ast.Name):
                assert node.id != "realism", where


def test_every_effect_field_is_in_the_hardware_profile():
    """The profile covers every field but the team's camera translation and the random
    mount spread (an eval's tool for many mounts; the profile's mount is the lab's fact)."""
    assert set(EFFECT_FIELDS) == set(HARDWARE) | {"camera_translation_error",
                                                  "camera_error_spread"}


# -- ablation --------------------------------------------------------------------------------------


def test_ablation_varies_one_effect_at_a_time_and_tabulates():
    """Each variant differs from nominal in its effect's fields only; all = the given settings;
    the table's change is against nominal."""
    from app.commands import ablation

    s = _hardware(0)
    v = ablation.variants(s)
    assert list(v)[0] == "nominal" and list(v)[-1] == "all" and len(v) == 18
    nominal = v["nominal"].realism
    assert nominal == RealismSettings(), "the nominal arena"
    for effect, fields in ablation.EFFECTS.items():
        r = v[effect].realism
        for f in EFFECT_FIELDS:
            want = getattr(s.realism, f) if f in fields else getattr(nominal, f)
            assert getattr(r, f) == want, (effect, f)
    assert v["all"] == s

    def fake(blob: str, seed: int) -> dict:
        r = Settings.model_validate_json(blob).realism
        score = 1000 - 100 * (r.image_noise_sigma > 0) - 300 * (r.frame_latency_s > 0)
        return {"seed": seed, "team": "blue", "strategy": "seed", "score": score,
                "stacked": {}, "elapsed_s": 1.0, "wall_s": 1.0, "safety": {"violations": 0},
                "profile": r.profile, "error": None,
                "perception": {"position_error_mm": {"median": 1.0 + seed, "p95": 2.0 + seed}}}

    result = ablation.run(s, range(0, 3), 1, worker=fake)
    rows = {r["effect"]: r for r in result["table"]}
    assert rows["nominal"]["change"] == 0 and rows["image_noise"]["change"] == -100
    assert rows["frame_latency"]["change"] == -300 and rows["all"]["change"] == -400
    assert rows["compute"]["position_error_mm_median"] == 2.0
    assert "| image_noise | 900 | -100 |" in ablation.table(result)
    with pytest.raises(ablation.AblationError):
        ablation.variants(Settings())


def test_ablation_reports_go_to_one_folder_per_variant(tmp_path):
    """With `reports`, each variant's matches get their own subfolder (the variants play the
    same seeds, so one folder would keep only the last variant's reports)."""
    from app.commands import ablation

    seen: dict[str, set] = {}

    def fake(blob: str, seed: int, reports: str | None = None) -> dict:
        r = Settings.model_validate_json(blob).realism
        key = "all" if r.profile == "hardware" else (
            "nominal" if r == RealismSettings() else "effect")
        seen.setdefault(key, set()).add(reports)
        return {"seed": seed, "team": "blue", "strategy": "seed", "score": 1000,
                "stacked": {}, "elapsed_s": 1.0, "wall_s": 1.0, "safety": {"violations": 0},
                "profile": r.profile, "error": None, "perception": {}}

    s = _hardware(0)
    ablation.run(s, range(0, 2), 1, worker=fake, reports=tmp_path)
    names = set(ablation.variants(s))
    assert {p.name for p in tmp_path.iterdir()} == names
    assert all(p.is_dir() for p in tmp_path.iterdir())
    assert seen["nominal"] == {str(tmp_path / "nominal")}
    assert seen["all"] == {str(tmp_path / "all")}
    assert len(seen["effect"]) == len(names) - 2, "one folder per effect"


def test_head_to_head_each_robot_has_its_own_hardware_camera_calibration():
    """Under the hardware profile the opponent's camera error is its own team's calibration;
    the world's effects are shared."""
    from settings.opponent import opponent_settings

    s = load_settings(env=NO_ENV, cli={"profile": "hardware", "team": "blue", "opponent": "seed"})
    theirs = opponent_settings(s)
    assert theirs.team == "red"
    assert_allclose(theirs.realism.camera_translation_error, HARDWARE_CAMERA_TRANSLATION["red"])
    assert theirs.realism.platform_height_error == s.realism.platform_height_error
    explicit = load_settings(overrides=["realism.camera_translation_error=[0.001, 0, 0]"],
                             env=NO_ENV, cli={"profile": "hardware", "opponent": "seed"})
    assert opponent_settings(explicit).realism.camera_translation_error == (0.001, 0, 0)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_motion_blur_smears_the_turning_table_and_leaves_a_still_scene_sharp():
    """Blur comes from the scene's motion: a fast disk smears its block in the frame; a still
    disk and a still arm give exactly the render."""
    from app.backends.sim import SimRobot, SimWorld

    diffs = {}
    for label, speed in (("still", 0.0), ("turning", 1.0)):
        s = _settings(9, motion_blur=True, exposure_s=0.2, turntable_speed_range=(speed, speed))
        with SimWorld(s, opponent=False) as w:
            robot = SimRobot(w)
            _over_turntable(w, robot, 0.15)
            T = robot.T_world_camera_true()
            sharp = robot.renderer.render(T).astype(float)
            diffs[label] = np.abs(robot.image(T).astype(float) - sharp)
    still, turning = diffs["still"], diffs["turning"]
    assert still.mean() < 0.01 and still.max() <= 3, "a still scene is (all but) not blurred"
    assert turning.max() > 60 and turning.mean() > 20 * max(still.mean(), 0.01)
