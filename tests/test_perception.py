"""Perception: tag poses from synthetic images, face fusion, ghosts, the turntable tracker."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from app.perception import (
    CUBE_SYMMETRIES, Perception, PerceptionError, Regions, TagDetector, TurntableError,
    TurntableTracker, canonical_pose,
)
from app.perception import synth
from app.perception.fuse import consensus, estimate_block
from app.perception.rotations import (
    angle_between, angle_modulo_symmetry, chordal_mean, rot_z, snap_upright, up_axis,
)
from settings.model import ArenaSettings

ARENA = ArenaSettings()
TAG_POS_TOL = 0.012  # [m] one tag, IPPE alone, 0.3-0.5 m away (grazing side faces: ~1 cm)
TAG_ROT_TOL = math.radians(4.0)  # [rad] one tag, IPPE alone (flips excluded by the view)
REST_POS_TOL = 0.001  # [m] a resting block refined from its corners
REST_ROT_TOL = math.radians(1.0)  # [rad] ditto
CANON_POS_TOL = 0.001  # [m] the 24 orientations agree this well on the centre
CANON_ROT_TOL = math.radians(1.0)  # [rad] and on the canonical rotation
OMEGA_RTOL = 0.01  # [1] turntable angular velocity after 3 s of tracking
PREDICT_TOL = 0.003  # [m] predicted turntable block position 2 s ahead
ROT_ATOL = 1e-9  # [1] exact rotation algebra
STATIC_XY = ((0.52, 0.13), (0.60, 0.21))  # [m] blue robot-local, on the static platform


def _resting(xy, yaw, face):
    return synth.resting_pose(xy, yaw, face, ARENA.platform_height, ARENA.block_size)


def _view(target, distance=0.4, tilt_deg=25.0, azimuth=0.7):
    return synth.orbit_camera(target, distance, math.radians(tilt_deg), azimuth)


def _errors(T, T_true):
    return (float(np.linalg.norm(T[:3, 3] - T_true[:3, 3])),
            angle_modulo_symmetry(T[:3, :3], T_true[:3, :3]))


# --- rotations -----------------------------------------------------------------------------

def test_cube_symmetries_form_the_rotation_group():
    """There are 24 distinct proper rotations, closed under composition."""
    S = CUBE_SYMMETRIES
    assert len(S) == 24
    assert all(abs(np.linalg.det(x) - 1.0) < ROT_ATOL for x in S)
    flat = {tuple(np.round(x).astype(int).ravel()) for x in S}
    assert len(flat) == 24
    for a in S[::5]:
        for b in S[::7]:
            assert tuple(np.round(a @ b).astype(int).ravel()) in flat


def test_chordal_mean_of_symmetric_twins_is_the_rotation():
    """Averaging a rotation's symmetric twins (modulo symmetry) gives the rotation back."""
    R = rot_z(0.3) @ snap_upright(np.eye(3))
    twins = [R @ S for S in CUBE_SYMMETRIES]
    M = chordal_mean(twins, R_ref=R)
    assert angle_between(M, R) < 1e-6


def test_snap_upright_makes_one_axis_vertical_and_keeps_yaw():
    """A slightly tilted rotation snaps to an axis exactly on +z, changing it by the tilt only."""
    tilt = math.radians(5.0)
    c, s = math.cos(tilt), math.sin(tilt)
    Rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    R = Rx @ rot_z(0.4)
    snapped = snap_upright(R)
    assert up_axis(snapped)[2] < 1e-9
    assert angle_between(snapped, R) == pytest.approx(tilt, abs=1e-9)


# --- detection -----------------------------------------------------------------------------

def test_single_tag_pose_from_a_synthetic_image():
    """Each tag seen in a render gives the block pose within the IPPE tolerance."""
    T_true = _resting(STATIC_XY[0], 0.5, 0)
    T_cam = _view((*STATIC_XY[0], 0.225), 0.35, 30.0)
    frame = synth.frame({0: T_true}, T_cam)
    obs = TagDetector(ARENA.tag_size, ARENA.block_size).detect(frame)
    assert {o.tag for o in obs} >= {0}, "the top tag was not detected"
    for o in obs:
        d, a = _errors(o.T_base_block(0), T_true)
        assert d < TAG_POS_TOL, f"tag {o.tag}: {d * 1000:.1f} mm"
        assert a < TAG_ROT_TOL, f"tag {o.tag}: {math.degrees(a):.1f} deg"


@pytest.mark.parametrize("face", range(6))
def test_resting_block_refined_to_a_millimetre(face):
    """A resting block with any face up is located within REST_POS_TOL / REST_ROT_TOL."""
    rng = np.random.default_rng(face)
    T_true = _resting(STATIC_XY[1], rng.uniform(0, 2 * np.pi), face)
    T_cam = _view((*STATIC_XY[1], 0.225), rng.uniform(0.3, 0.5), rng.uniform(0, 40),
                  rng.uniform(0, 2 * np.pi))
    frame = synth.frame({1: T_true}, T_cam, noise=2.0, rng=rng)
    (est,) = Perception(ARENA, "blue").estimate(frame)
    d, a = _errors(est.T_base_block, T_true)
    assert est.resting
    assert d < REST_POS_TOL, f"face {face} up: {d * 1000:.2f} mm"
    assert a < REST_ROT_TOL, f"face {face} up: {math.degrees(a):.2f} deg"


def test_detector_rejects_a_bad_refinement_name():
    """An unknown corner refinement method is refused with the valid names."""
    with pytest.raises(PerceptionError, match="subpix"):
        TagDetector(refine="bogus")


# --- fusion --------------------------------------------------------------------------------

def test_all_24_orientations_give_the_same_canonical_block():
    """The same cube in space, with any of its 24 orientations, has one canonical estimate."""
    T0 = _resting(STATIC_XY[0], 0.2, 0)
    T_cam = _view((*STATIC_XY[0], 0.225), 0.35, 30.0, 2.0)
    P = Perception(ARENA, "blue")
    want = canonical_pose(T0)
    for k, S in enumerate(CUBE_SYMMETRIES):
        T = T0.copy()
        T[:3, :3] = T0[:3, :3] @ S
        (est,) = P.estimate(synth.frame({2: T}, T_cam))
        got = canonical_pose(est.T_base_block)
        np.testing.assert_allclose(got[:3, 3], want[:3, 3], atol=CANON_POS_TOL,
                                   err_msg=f"orientation {k}")
        assert angle_between(got[:3, :3], want[:3, :3]) < CANON_ROT_TOL, f"orientation {k}"


def _tilted(T_camera_tag, angle):
    out = T_camera_tag.copy()
    c, s = math.cos(angle), math.sin(angle)
    out[:3, :3] = out[:3, :3] @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return out


def test_a_flipped_face_is_rejected_by_the_other_faces():
    """A tag whose both hypotheses are 40 degrees off is dropped; the block stays right."""
    T_true = _resting(STATIC_XY[0], 0.9, 3)
    T_cam = _view((*STATIC_XY[0], 0.225), 0.35, 35.0, 0.3)
    obs = TagDetector().detect(synth.frame({0: T_true}, T_cam))
    assert len(obs) >= 3, "this view should show three faces"
    flipped = tuple(_tilted(T, math.radians(40)) for T in obs[0].T_camera_tag)
    bad = replace(obs[0], T_camera_tag=flipped)
    T, kept, rejected = consensus([bad, *obs[1:]], ARENA.block_size)
    assert rejected == 1 and bad not in kept
    assert _errors(T, T_true)[1] < TAG_ROT_TOL


def test_gravity_picks_the_upright_hypothesis_of_a_lone_tag():
    """When IPPE ranks a 30-degree flip first, the upright second hypothesis is chosen."""
    T_true = _resting(STATIC_XY[0], 0.4, 0)
    T_cam = _view((*STATIC_XY[0], 0.225), 0.4, 10.0)
    obs = [o for o in TagDetector().detect(synth.frame({0: T_true}, T_cam)) if o.face == 0]
    good = obs[0].T_camera_tag[0]
    flipped = replace(obs[0], T_camera_tag=(_tilted(good, math.radians(30)), good),
                      reprojection_px=(0.1, 0.3))
    est = estimate_block([flipped], None, ARENA.tag_size, ARENA.block_size)
    assert _errors(est.T_base_block, T_true)[1] < TAG_ROT_TOL


# --- ghosts and tracks ---------------------------------------------------------------------

def test_a_block_seen_in_one_frame_only_is_not_confirmed():
    """One frame gives a raw detection but no confirmed block; a second agreeing frame does."""
    T_true = _resting(STATIC_XY[0], 0.3, 0)
    P = Perception(ARENA, "blue")
    raw = P.update(synth.frame({1: T_true}, _view((*STATIC_XY[0], 0.225)), t=1.0))
    assert [d.name for d in raw] == ["cube1_static"]
    assert P.blocks(now=1.0) == {}
    P.update(synth.frame({1: T_true}, _view((*STATIC_XY[0], 0.225), 0.45, 15.0, 2.0), t=1.5))
    confirmed = P.blocks(now=1.5)
    assert list(confirmed) == ["cube1_static"]
    assert confirmed["cube1_static"].frames == 2
    assert 0 < confirmed["cube1_static"].confidence <= 1


def test_a_block_outside_the_regions_is_not_confirmed():
    """A block between the platforms is detected every frame but never returned by blocks()."""
    xy = (0.35, 0.0)
    T_true = _resting(xy, 0.3, 0)
    P = Perception(ARENA, "blue")
    for t in (0.0, 0.5, 1.0):
        assert P.update(synth.frame({2: T_true}, _view((*xy, 0.225)), t=t))
    assert P.blocks(now=1.0) == {}
    assert P.track("cube2_static").frames == 3


def test_a_moved_block_follows_its_newest_confirmed_pose():
    """After two frames at a new place a block is reported there; one stray frame is ignored."""
    A, B = _resting(STATIC_XY[0], 0.3, 0), _resting(STATIC_XY[1], 1.0, 0)
    view = _view((0.56, 0.17, 0.225), 0.45, 10.0)
    P = Perception(ARENA, "blue")
    for t, T in ((0.0, A), (0.5, A), (1.0, A), (1.5, B)):
        P.update(synth.frame({3: T}, view, t=t))
    assert _errors(P.blocks()["cube3_static"].T_base_block, A)[0] < REST_POS_TOL
    P.update(synth.frame({3: B}, view, t=2.0))
    assert _errors(P.blocks()["cube3_static"].T_base_block, B)[0] < REST_POS_TOL
    P.forget("cube3_static")
    assert P.blocks() == {}


def test_red_team_regions_mirror_blue():
    """The red team's static platform is the blue one mirrored in y, and its turntable too."""
    blue, red = Regions(ARENA, "blue"), Regions(ARENA, "red")
    assert red.all[0].centre == (blue.all[0].centre[0], -blue.all[0].centre[1])
    assert red.turntable_centre[1] == pytest.approx(-blue.turntable_centre[1])
    with pytest.raises(ValueError, match="team"):
        Perception(ARENA, "green")


# --- the turntable -------------------------------------------------------------------------

def _spin_samples(tracker, omega, names_angles, radius, times, noise, rng, centre):
    for t in times:
        for name, a0 in names_angles:
            a = a0 + omega * t
            T = np.eye(4)
            T[:3, :3] = rot_z(a)
            T[:3, 3] = [centre[0] + radius * math.cos(a) + rng.normal(0, noise),
                        centre[1] + radius * math.sin(a) + rng.normal(0, noise), 0.225]
            tracker.add(name, t, T)


def test_turntable_estimate_converges_to_the_true_angular_velocity():
    """3 s of 10 Hz samples of three blocks (0.5 mm noise) give omega within 1%."""
    rng = np.random.default_rng(4)
    centre, omega, r = (0.0, -0.99), 0.0523, 0.2413
    tr = TurntableTracker(centre, omega_prior=0.0)
    _spin_samples(tr, omega, [("a", 0.1), ("b", 2.0), ("c", -2.5)], r, np.arange(0, 3.0, 0.1),
                  0.0005, rng, centre)
    assert tr.omega == pytest.approx(omega, rel=OMEGA_RTOL)
    assert tr.omega_sigma < OMEGA_RTOL * omega
    T, sigma = tr.predict("b", 5.0)
    a = 2.0 + omega * 5.0
    want = np.array([centre[0] + r * math.cos(a), centre[1] + r * math.sin(a)])
    assert np.linalg.norm(T[:2, 3] - want) < PREDICT_TOL
    assert 0 < sigma < PREDICT_TOL


def test_turntable_unwraps_angles_across_pi():
    """A block crossing the -x axis (angle +-pi) still gives the right angular velocity."""
    rng = np.random.default_rng(5)
    centre, omega = (0.0, 0.99), 0.0523
    tr = TurntableTracker(centre, omega_prior=omega)
    _spin_samples(tr, omega, [("x", math.pi - 0.05)], 0.24, np.arange(0, 3.0, 0.1), 0.0002,
                  rng, centre)
    assert tr.omega == pytest.approx(omega, rel=OMEGA_RTOL)
    assert tr.angle("x", 3.0) > math.pi  # unwrapped, not jumped back by 2 pi


def test_turntable_refuses_unknown_blocks_and_old_samples():
    """Predicting an unseen block or adding an out-of-order sample raises a helpful error."""
    tr = TurntableTracker((0.0, -0.99))
    with pytest.raises(TurntableError, match="cube9_dynamic"):
        tr.predict("cube9_dynamic", 1.0)
    T = np.eye(4)
    T[:3, 3] = [0.24, -0.99, 0.225]
    tr.add("a", 1.0, T)
    with pytest.raises(ValueError, match="older"):
        tr.add("a", 0.5, T)


def test_turntable_blocks_are_fused_in_the_rotating_frame():
    """Frames of a turning block over 2 s fuse to its pose at the newest frame, not a smear."""
    arena = ArenaSettings()
    centre = np.array([0.0, -arena.base_world_y])
    P = Perception(arena, "blue")
    T0 = _resting((0.0, 0.0), 0.2, 0)
    r, a0 = 0.2413, 1.3
    truth = None
    for t in np.arange(0.0, 2.01, 0.25):
        a = a0 + arena.turntable_speed * t
        truth = T0.copy()
        truth[:3, :3] = rot_z(a) @ T0[:3, :3]
        truth[:2, 3] = centre + r * np.array([math.cos(a), math.sin(a)])
        P.update(synth.frame({9: truth}, _view(truth[:3, 3], 0.4, 20.0, 0.5), t=float(t)))
    d = P.blocks()["cube9_dynamic"]
    assert d.frames == 9 and d.kind == "dynamic"
    assert _errors(d.T_base_block, truth)[0] < REST_POS_TOL
    T_pred, _ = P.predict("cube9_dynamic", 2.0)
    assert _errors(T_pred, truth)[0] < REST_POS_TOL


def test_one_detection_turned_on_says_where_the_block_is_now_not_where_its_track_says():
    """predict_from turns a single frame's detection on at the measured speed: a block seen
    12 mm further along the ring than its track of 6 s put it is predicted there, 1 s on,
    while the track's own prediction stays put (its fit drops the frame as an outlier)."""
    arena = ArenaSettings()
    centre = np.array([0.0, -arena.base_world_y])
    P = Perception(arena, "blue")
    T0 = _resting((0.0, 0.0), 0.2, 0)
    r, a0, w = 0.2413, 1.3, arena.turntable_speed

    def on_ring(a):
        T = T0.copy()
        T[:3, :3] = rot_z(a) @ T0[:3, :3]
        T[:2, 3] = centre + r * np.array([math.cos(a), math.sin(a)])
        return T

    for t in np.arange(0.0, 6.01, 0.25):
        P.update(synth.frame({9: on_ring(a0 + w * t)}, _view(on_ring(a0 + w * t)[:3, 3], 0.4,
                                                              20.0, 0.5), t=float(t)))
    late = 0.012 / r  # [rad] the block 12 mm further on than its track
    seen = on_ring(a0 + late + w * 6.5)
    (d,) = P.update(synth.frame({9: seen}, _view(seen[:3, 3], 0.4, 20.0, 0.5), t=6.5))
    truth = on_ring(a0 + late + w * 7.5)
    assert _errors(P.predict_from(d, 7.5), truth)[0] < REST_POS_TOL
    tracked, _ = P.predict("cube9_dynamic", 7.5)
    assert _errors(tracked, truth)[0] > 0.010, "the track does not follow one new frame"


def test_blocks_on_the_opponent_platform_are_refined_but_not_confirmed():
    """A block resting on the other team's platform is pinned to its height, yet not ours."""
    xy = (0.562, -(0.169 + 2 * ARENA.base_world_y))  # red's static platform, blue robot-local
    T_true = _resting(xy, 0.7, 2)
    P = Perception(ARENA, "blue")
    for t in (0.0, 0.5):
        (d,) = P.update(synth.frame({5: T_true}, _view((*xy, 0.225), 0.4, 20.0), t=t))
    assert _errors(d.T_base_block, T_true)[0] < REST_POS_TOL
    assert P.blocks() == {}


# --- simulator frames (app.backends.sim) ---------------------------------------------------

SIM_POS_TOL = 0.002  # [m] block centre against the simulator's ground truth
SIM_ROT_TOL = math.radians(1.0)  # [rad] rotation modulo symmetry, ditto
SIM_CAMERA_HEIGHT = 0.40  # [m] camera above the block tops' plane
TRACK_HZ = 5.0  # [Hz] frames while tracking the turntable
TRACK_S = 3.0  # [s]


def _sim(seed: int):
    from app.backends.sim.robot import SimRobot
    from app.backends.sim.world import SimWorld
    from settings.model import Settings, SimSettings

    settings = Settings(seed=seed, sim=SimSettings(charge_compute=False))
    world = SimWorld(settings)
    return settings, world, SimRobot(world)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_wrist_camera_frame_matches_simulator_ground_truth():
    """From the arm's own camera over the static platform, every static block is within 2 mm."""
    from app.backends.sim.world import ARM_JOINTS
    from motion import kinematics, panda

    settings, world, robot = _sim(seed=2)
    try:
        cam = np.array([*settings.arena.static_platform_xy, 0.25 + SIM_CAMERA_HEIGHT])
        T_tcp = np.eye(4)
        T_tcp[:3, :3] = np.diag([1.0, -1.0, -1.0])  # top-down
        T_tcp[:3, 3] = cam - T_tcp[:3, :3] @ robot.T_ee_camera[:3, 3]
        q = kinematics.inverse(T_tcp, panda.Q_NEUTRAL)
        for j, qj in zip(ARM_JOINTS, q):
            world.p.resetJointState(robot.body, j, float(qj))
        frame = robot.camera()
        truth = {world.blocks[n].block: T for n, T in world.block_poses_local("blue").items()}
        P = Perception(settings.arena, "blue")
        found = {e.block: e for e in P.estimate(frame)}
        assert set(range(4)) <= set(found), f"static blocks found: {sorted(found)}"
        for b in range(4):
            d, a = _errors(found[b].T_base_block, truth[b])
            assert d < SIM_POS_TOL, f"cube{b}: {d * 1000:.2f} mm"
            assert a < SIM_ROT_TOL, f"cube{b}: {math.degrees(a):.2f} deg"
    finally:
        world.close()


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_turntable_tracking_on_simulator_frames():
    """3 s of simulator frames of the turning table give omega within 1% and a true forecast."""
    settings, world, robot = _sim(seed=4)
    try:
        a = settings.arena
        P = Perception(a, "blue")
        target = (0.0, -a.base_world_y + a.dynamic_radius, 0.225)  # the ring's nearest point
        T_cam = _view(target, 0.45, 20.0, math.pi / 2)
        T_world_base = robot.T_world_base
        steps = int(round(1.0 / (TRACK_HZ * world.dt)))
        for _ in range(int(TRACK_S * TRACK_HZ) + 1):
            image = robot.renderer.render(T_world_base @ T_cam)
            P.update(replace(robot.camera(), image=image, T_base_camera=T_cam, t=world.t))
            world.step(steps)
        assert P.turntable.omega == pytest.approx(a.turntable_speed, rel=OMEGA_RTOL)
        names = P.turntable.names
        assert names, "no turntable block was tracked"
        t_future = world.t + 2.0
        world.step(int(round(2.0 / world.dt)))
        truth = world.block_poses_local("blue")
        for name in names:
            T_pred, sigma = P.predict(name, t_future)
            d, _ = _errors(T_pred, truth[name])
            assert d < PREDICT_TOL, f"{name}: {d * 1000:.2f} mm (sigma {sigma * 1000:.2f} mm)"
    finally:
        world.close()


def test_pose_errors_read_distance_and_symmetric_angle():
    """A 3 mm shift and a quarter turn plus 2 degrees read as 3 mm and 2 degrees."""
    from app.perception.accuracy import pose_errors, summary

    T_true = _resting(STATIC_XY[0], 0.1, 0)
    T_bel = T_true.copy()
    T_bel[:3, :3] = rot_z(math.pi / 2 + math.radians(2.0)) @ T_true[:3, :3]
    T_bel[0, 3] += 0.003
    mm, deg = pose_errors(T_bel, T_true)
    assert mm == pytest.approx(3.0, abs=1e-6)
    assert deg == pytest.approx(2.0, abs=1e-6)
    out = summary([mm, 1.0, 5.0])
    assert out["median"] == pytest.approx(3.0) and out["n"] == 3


STATS_ATOL = 1e-9  # [mm] statistics of exact inputs
ANGLE_ATOL_DEG = 1e-6  # [deg] angles through acos keep about half the digits


def test_pose_errors_read_a_shift_along_every_axis_and_a_tilt():
    """A (1, -2, 2) mm shift reads 3 mm; a tilt of 5 deg about a level axis on top of a
    half turn (a cube symmetry) reads 5 deg."""
    from app.perception.accuracy import pose_errors

    T_true = _resting(STATIC_XY[1], 0.4, 2)
    T_bel = T_true.copy()
    T_bel[:3, 3] += (0.001, -0.002, 0.002)
    tilt = cv2.Rodrigues(np.array([0.6, 0.8, 0.0]) * math.radians(5.0))[0]
    T_bel[:3, :3] = tilt @ rot_z(math.pi) @ T_true[:3, :3]
    mm, deg = pose_errors(T_bel, T_true)
    assert mm == pytest.approx(3.0, abs=STATS_ATOL)
    assert deg == pytest.approx(5.0, abs=ANGLE_ATOL_DEG)


def test_summary_reads_the_median_and_the_95th_percentile():
    """0, 1, ..., 19 and one outlier of 100 (21 values): median 10 (not the mean, 14.3), p95
    19 (the 20th of 21 sorted values, linear interpolation: index 0.95 x 20 = 19), not the
    outlier; 20 values 1..20 give p95 19.05; none give None."""
    from app.perception.accuracy import summary

    out = summary([float(v) for v in range(20)][::-1] + [100.0])  # order does not matter
    assert out == {"median": pytest.approx(10.0, abs=STATS_ATOL),
                   "p95": pytest.approx(19.0, abs=STATS_ATOL), "n": 21}
    out = summary([float(v) for v in range(1, 21)])
    assert out["median"] == pytest.approx(10.5) and out["p95"] == pytest.approx(19.05)
    assert summary([]) == {"median": None, "p95": None, "n": 0}


def test_the_audit_compares_only_the_beliefs_each_frame_refreshed():
    """The run report's perception statistics take, per frame, the blocks whose belief that
    frame made (not an older belief, not a ghost the truth lacks): shifted 1, 2, 4 mm and
    turned 0.5, 1, 3 deg, median 2 mm and 1 deg, p95 (linear interpolation) 3.8 mm, 2.8 deg."""
    from app.match.audit import AuditedPerception
    from states.blackboard import Detection
    from states.robot import CameraFrame

    truth = {f"cube{i}_static": _resting(STATIC_XY[i % 2], 0.3 * i, 0) for i in range(3)}

    def believed(block, mm, deg, t):
        T = _resting(STATIC_XY[block % 2], 0.3 * block + math.radians(deg), 0)
        T[0, 3] += mm / 1000.0
        return Detection(f"cube{block}_static", block, "static", T, t, 1, 1, 1.0)

    class Beliefs:
        """Test double of Perception: its beliefs after each frame (by the frame's time)."""

        by_t = {1.0: [believed(0, 1.0, 0.5, 1.0), believed(1, 2.0, 1.0, 1.0)],
                2.0: [believed(0, 9.0, 9.0, 1.0),  # frame 1's belief: not compared again
                      believed(2, 4.0, 3.0, 2.0),
                      believed(3, 50.0, 50.0, 2.0)]}  # a ghost: no truth to compare

        def update(self, frame):
            return self.by_t[frame.t]

        def blocks(self, now=None):
            return {d.name: d for d in self.by_t[now]}

    audit = AuditedPerception(Beliefs(), lambda: truth)
    for t in (1.0, 2.0):
        audit.update(CameraFrame(np.zeros((2, 2, 3), np.uint8), np.eye(3), np.eye(4), t))
    stats = audit.stats()
    assert stats["position_error_mm"] == {"median": pytest.approx(2.0, abs=STATS_ATOL),
                                          "p95": pytest.approx(3.8, abs=STATS_ATOL), "n": 3}
    assert stats["yaw_error_deg"] == {"median": pytest.approx(1.0, abs=ANGLE_ATOL_DEG),
                                      "p95": pytest.approx(2.8, abs=ANGLE_ATOL_DEG), "n": 3}


def test_a_turntable_block_seen_again_after_a_turn_gets_a_fresh_track():
    """A turntable block out of view for longer than STALE_TURNTABLE_S starts a new track: its
    pose is the new frames' alone (old frames turned on over most of a turn are off by cm)."""
    from app.perception import perception as module

    STALE_TURNTABLE_S = 20.0
    assert module.STALE_TURNTABLE_S <= STALE_TURNTABLE_S

    centre = (0.0, -0.99)  # [m] blue's turntable centre, robot-local
    r = 0.2413

    def on_ring(angle):
        xy = (centre[0] + r * math.cos(angle), centre[1] + r * math.sin(angle))
        return synth.resting_pose(xy, 0.4 + angle, 0, ARENA.turntable_height, ARENA.block_size)

    P = Perception(ARENA, "blue")
    a0 = math.pi / 2 - 0.3
    for t in (0.0, 0.5, 1.0):
        T = on_ring(a0 + ARENA.turntable_speed * t)
        P.update(synth.frame({9: T}, _view(T[:3, 3], 0.35, 10.0), t=t))
    t_back = 1.0 + STALE_TURNTABLE_S + 5.0
    moved = 0.006 / r  # [rad] 6 mm off where the old track says: within its agreement tolerance
    for t in (t_back, t_back + 0.25):
        T_new = on_ring(a0 + moved + ARENA.turntable_speed * t)
        P.update(synth.frame({9: T_new}, _view(T_new[:3, 3], 0.35, 10.0), t=t))
    d = P.blocks()["cube9_dynamic"]
    assert d.frames == 2
    assert _errors(d.T_base_block, T_new)[0] < REST_POS_TOL


# --- the turntable tracker's fit, exactly: noise-free samples ---------------------------------

TT_CENTRE = (0.0, -0.99)  # [m] robot-local turntable centre (blue)
TT_OMEGA = 0.0523  # [rad/s]
TT_ATOL = 1e-9  # [rad, m] exact algebra on noise-free samples


def _ring_pose(angle: float, r: float, centre=TT_CENTRE) -> np.ndarray:
    """A block on the ring at `angle` about the centre, turned with it (yaw = angle)."""
    T = np.eye(4)
    T[:3, :3] = rot_z(angle)
    T[:3, 3] = (centre[0] + r * math.cos(angle), centre[1] + r * math.sin(angle), 0.225)
    return T


def _track(tr, name, phase, r, times, omega=TT_OMEGA):
    for t in times:
        tr.add(name, float(t), _ring_pose(phase + omega * t, r))


def test_turntable_window_must_be_positive():
    for bad in (0.0, -1.0):
        with pytest.raises(ValueError, match="window_s must be > 0"):
            TurntableTracker(TT_CENTRE, window_s=bad)
    assert TurntableTracker(TT_CENTRE, window_s=1e-3).window_s == 1e-3


def test_turntable_fit_reads_omega_phases_radii_and_turns_the_last_pose():
    """Two blocks on exact circles: omega, each phase (at time 0, wrapped), angle, radius and
    the predicted pose are the true ones; the prediction turns the block's orientation too."""
    tr = TurntableTracker(TT_CENTRE, omega_prior=0.0)
    times = np.arange(10.0, 13.0, 0.1)
    _track(tr, "a", 0.3, 0.24, times)
    _track(tr, "b", 1.0, 0.18, times)
    assert tr.fitted and tr.names == ["a", "b"]
    assert tr.omega == pytest.approx(TT_OMEGA, abs=TT_ATOL)
    assert tr.phase("a") == pytest.approx(0.3, abs=1e-7)
    assert tr.phase("b") == pytest.approx(1.0, abs=1e-7)
    assert tr.angle("b", 20.0) == pytest.approx(1.0 + TT_OMEGA * 20.0, abs=1e-7)
    assert tr.radius("a") == pytest.approx(0.24, abs=TT_ATOL)
    assert tr.radius("b") == pytest.approx(0.18, abs=TT_ATOL)
    T, sigma = tr.predict("a", 20.0)
    np.testing.assert_allclose(T, _ring_pose(0.3 + TT_OMEGA * 20.0, 0.24), atol=1e-7,
                               err_msg="predicted pose of a")
    assert sigma > 0


def test_turntable_phase_is_wrapped_to_minus_pi_pi():
    """A block whose angle at time 0 is past pi reads its phase wrapped."""
    tr = TurntableTracker(TT_CENTRE, omega_prior=TT_OMEGA)
    _track(tr, "a", 3.0, 0.24, np.arange(0.0, 3.0, 0.1))
    tr2 = TurntableTracker(TT_CENTRE, omega_prior=TT_OMEGA)
    _track(tr2, "a", 3.0 + 2 * math.pi, 0.24, np.arange(0.0, 3.0, 0.1))
    assert tr2.phase("a") == pytest.approx(3.0, abs=1e-7)
    tr3 = TurntableTracker(TT_CENTRE, omega_prior=-TT_OMEGA)
    _track(tr3, "a", 3.2, 0.24, np.arange(0.0, 3.0, 0.1), omega=-TT_OMEGA)
    assert tr3.phase("a") == pytest.approx(3.2 - 2 * math.pi, abs=1e-7)
    assert tr.phase("a") == pytest.approx(3.0, abs=1e-7)


def test_turntable_omega_sigma_and_the_prediction_sigma_follow_the_fit_s_covariance():
    """Noise-free samples of one block: the fit's residual is floored at ANGLE_NOISE_FLOOR,
    so omega's 1-sigma is floor / (r sqrt(sum (t - t_mean)^2)) and a prediction's is
    sqrt(RADIUS_NOISE_FLOOR^2 + r^2 var) with var = floor^2 (dt^2 / (r^2 S) + 1 / (r^2 n))."""
    from app.perception import turntable

    r = 0.24
    times = np.arange(0.0, 3.0, 0.1)
    tr = TurntableTracker(TT_CENTRE, omega_prior=0.0)
    _track(tr, "a", 0.5, r, times)
    S = float(np.sum((times - times.mean()) ** 2))
    floor = turntable.ANGLE_NOISE_FLOOR
    assert tr.omega_sigma == pytest.approx(floor / (r * math.sqrt(S)), rel=1e-6)
    dt = 5.0 - times.mean()
    var = floor**2 * (dt**2 / (r**2 * S) + 1.0 / (r**2 * len(times)))
    _, sigma = tr.predict("a", 5.0)
    assert sigma == pytest.approx(math.sqrt(turntable.RADIUS_NOISE_FLOOR**2 + r * r * var),
                                  rel=1e-6)


def test_turntable_before_a_fit_uses_the_prior_and_its_tenth_as_uncertainty():
    """Samples spanning less than MIN_SPAN_S: no fit, omega is the prior, omega_sigma inf; a
    prediction turns the last sample on at the prior, its variance (floor / r)^2 + dt^2
    (prior / 10)^2; once the samples span MIN_SPAN_S there is a fit."""
    from app.perception import turntable

    tr = TurntableTracker(TT_CENTRE, omega_prior=0.05)
    assert not tr.fitted and tr.omega == 0.05 and tr.omega_sigma == math.inf
    r = 0.2
    span = turntable.MIN_SPAN_S
    _track(tr, "a", 1.0, r, [1.0, 1.0 + 0.9 * span], omega=0.05)
    assert not tr.fitted and tr.omega == 0.05 and tr.omega_sigma == math.inf
    t_last = 1.0 + 0.9 * span
    dt = 3.0 - t_last
    assert tr.angle("a", 3.0) == pytest.approx(1.0 + 0.05 * t_last + 0.05 * dt, abs=1e-9)
    var = (turntable.ANGLE_NOISE_FLOOR / r) ** 2 + dt * dt * (0.1 * 0.05) ** 2
    T, sigma = tr.predict("a", 3.0)
    assert sigma == pytest.approx(math.sqrt(turntable.RADIUS_NOISE_FLOOR**2 + r * r * var),
                                  rel=1e-9)
    np.testing.assert_allclose(T, _ring_pose(1.0 + 0.05 * 3.0, r), atol=1e-9)
    tr.add("a", 1.0 + span, _ring_pose(1.0 + 0.05 * (1.0 + span), r))
    assert tr.fitted


def test_turntable_block_seen_once_is_turned_on_at_the_fitted_omega():
    """A block seen once, within the window beside another block's samples: its one sample
    joins the fit with a phase of its own (the block outside the window is the next test's),
    and it is turned on at the fitted omega, its variance growing with omega's."""
    from app.perception import turntable

    tr = TurntableTracker(TT_CENTRE, omega_prior=0.0, window_s=2.0)
    _track(tr, "a", 0.5, 0.24, np.arange(0.0, 3.0, 0.1))
    tr.add("late", 1.0, _ring_pose(2.0 + TT_OMEGA * 1.0, 0.2))  # 1.9 s before the newest
    assert tr.omega == pytest.approx(TT_OMEGA, abs=TT_ATOL)
    assert tr.angle("late", 6.0) == pytest.approx(2.0 + TT_OMEGA * 6.0, abs=1e-9)
    var_om = tr.omega_sigma**2
    var = (turntable.ANGLE_NOISE_FLOOR / 0.2) ** 2 + 25.0 * var_om
    _, sigma = tr.predict("late", 6.0)
    assert sigma == pytest.approx(math.sqrt(turntable.RADIUS_NOISE_FLOOR**2 + 0.04 * var),
                                  rel=1e-6)


def test_turntable_window_drops_samples_older_than_it_before_the_newest():
    """A first stretch at another speed, older than the window before the newest sample, does
    not enter the fit; a window long enough to hold it does."""
    times_old, times_new = np.arange(0.0, 3.0, 0.1), np.arange(20.0, 23.0, 0.1)
    fits = {}
    for window in (12.0, 30.0):
        tr = TurntableTracker(TT_CENTRE, omega_prior=0.0, window_s=window)
        _track(tr, "a", 0.1, 0.24, times_old, omega=0.02)
        _track(tr, "b", 1.5 - 20.0 * TT_OMEGA, 0.24, times_new)
        fits[window] = tr.omega
    assert fits[12.0] == pytest.approx(TT_OMEGA, abs=TT_ATOL)
    assert abs(fits[30.0] - TT_OMEGA) > 1e-4
    tr = TurntableTracker(TT_CENTRE, omega_prior=0.0, window_s=3.0)
    _track(tr, "a", 0.1, 0.24, [0.0])
    _track(tr, "a", 0.1, 0.24, np.arange(3.0, 6.0, 0.1), omega=TT_OMEGA)
    # the sample at 0 is 5.9 s before the newest: out; the fit is the later ones' exactly
    assert tr.omega == pytest.approx(TT_OMEGA, abs=TT_ATOL)
    tr = TurntableTracker(TT_CENTRE, omega_prior=0.0, window_s=2.9)
    _track(tr, "a", 0.0, 0.24, [0.0], omega=TT_OMEGA)
    _track(tr, "a", 0.0, 0.24, [2.9])  # exactly window_s before the newest: in
    assert tr.fitted


def test_turntable_drops_one_outlier_and_keeps_at_least_three_samples():
    """One sample 0.2 rad off among 30 exact ones: dropped (beyond OUTLIER_SIGMAS), the fit
    exact again; with only three samples in all nothing is dropped."""
    tr = TurntableTracker(TT_CENTRE, omega_prior=0.0)
    times = np.arange(0.0, 3.0, 0.1)
    for k, t in enumerate(times):
        off = 0.2 if k == 15 else 0.0
        tr.add("a", float(t), _ring_pose(0.4 + TT_OMEGA * t + off, 0.24))
    assert tr.omega == pytest.approx(TT_OMEGA, abs=1e-7)
    assert tr.phase("a") == pytest.approx(0.4, abs=1e-7)
    small = TurntableTracker(TT_CENTRE, omega_prior=0.0)
    for t, off in ((0.0, 0.0), (0.3, 0.0), (0.6, 0.2)):
        small.add("a", t, _ring_pose(0.4 + TT_OMEGA * t + off, 0.24))
    # least squares of the three: slope of (0, 0), (0.3, 0.3 w), (0.6, 0.6 w + 0.2)
    t3 = np.array([0.0, 0.3, 0.6])
    a3 = 0.4 + TT_OMEGA * t3 + np.array([0.0, 0.0, 0.2])
    slope = float(np.polyfit(t3, a3, 1)[0])
    assert small.omega == pytest.approx(slope, abs=1e-9)


def test_turntable_keeps_the_last_max_samples_per_block_and_forgets_a_block():
    """MAX_SAMPLES per block: the oldest go (the radius is the kept samples' mean); forget()
    drops a block and its samples, and asking about it then names the known ones."""
    from app.perception import turntable

    tr = TurntableTracker(TT_CENTRE, omega_prior=TT_OMEGA)
    n_old = 50
    times = np.arange(turntable.MAX_SAMPLES + n_old) * 0.01
    for k, t in enumerate(times):
        tr.add("a", float(t), _ring_pose(0.2 + TT_OMEGA * t, 0.30 if k < n_old else 0.20))
    assert tr.radius("a") == pytest.approx(0.20, abs=TT_ATOL)
    _track(tr, "b", 1.0, 0.2, times[-3:])
    tr.forget("a")
    assert tr.names == ["b"]
    with pytest.raises(TurntableError, match=r"'a'.*\['b'\]"):
        tr.radius("a")
    with pytest.raises(TurntableError, match=r"'a'.*\['b'\]"):
        tr.angle("a", 1.0)
    tr.forget("never seen")  # nothing to forget: no error
    assert tr.names == ["b"]


def test_turntable_refits_after_every_new_sample_and_forget():
    """The fit follows the samples: one more block or one forgotten changes the answer at
    once (no stale fit)."""
    tr = TurntableTracker(TT_CENTRE, omega_prior=0.0)
    _track(tr, "a", 0.1, 0.24, np.arange(0.0, 3.0, 0.1), omega=0.02)
    assert tr.omega == pytest.approx(0.02, abs=TT_ATOL)
    _track(tr, "b", 0.5, 0.24, np.arange(0.0, 3.0, 0.1), omega=0.06)
    assert tr.omega == pytest.approx(0.04, abs=1e-6)  # equal weights: the mean slope
    tr.forget("a")
    assert tr.omega == pytest.approx(0.06, abs=TT_ATOL)


@pytest.mark.parametrize("resume", [13.0, 28.0], ids=["most_of_a_turn", "two_turns_and_more"])
def test_turntable_unwraps_with_the_fitted_omega_across_a_long_gap(resume):
    """A block seen again after a gap, at a fast 0.5 rad/s: most of a turn (10 s, 5 rad), or
    two turns and a bit (25 s, 12.55 rad: two turns less 0.016 rad). Its angle is put on the
    turn nearest the one the fitted omega (not the prior) predicts (4 pi on, not 2 pi, after
    the longer gap), so the fit holds."""
    w = 0.5  # [rad/s]
    tr = TurntableTracker(TT_CENTRE, omega_prior=0.0, window_s=60.0)
    _track(tr, "a", 0.0, 0.24, np.arange(0.0, 3.0, 0.1), omega=w)
    assert tr.omega == pytest.approx(w, abs=TT_ATOL)
    _track(tr, "a", 0.0, 0.24, np.arange(resume, resume + 1.0, 0.1), omega=w)
    assert tr.omega == pytest.approx(w, abs=1e-7)
    assert tr.angle("a", resume + 1.0) == pytest.approx(w * (resume + 1.0), abs=1e-6)


def test_turntable_weights_each_block_by_its_radius():
    """Two blocks at different speeds: the fit's omega is their slopes' mean weighted by the
    squared radius (angle noise ~ position noise / r)."""
    times = np.arange(0.0, 3.0, 0.1)
    tr = TurntableTracker(TT_CENTRE, omega_prior=0.0)
    _track(tr, "a", 0.1, 0.30, times, omega=0.02)
    _track(tr, "b", 0.5, 0.10, times, omega=0.06)
    assert tr.omega == pytest.approx((0.09 * 0.02 + 0.01 * 0.06) / 0.10, abs=1e-6)


def test_turntable_recent_omega_sees_a_stall_the_full_window_lags_behind():
    """A block turning for 10 s, then stopped for 3: the last 2 s alone give 0 rad/s (its
    1-sigma floor / (r sqrt(S)) of those samples), the full window still most of the speed;
    no samples, or a recent span under MIN_SPAN_S, give None."""
    from app.perception import turntable

    tr = TurntableTracker(TT_CENTRE, omega_prior=TT_OMEGA)
    assert tr.recent_omega(2.0) is None
    r = 0.24
    _track(tr, "a", 0.2, r, np.arange(0.0, 10.0, 0.1))
    stopped = 0.2 + TT_OMEGA * 9.9
    late = np.arange(10.0, 13.0, 0.1)
    for t in late:
        tr.add("a", float(t), _ring_pose(stopped, r))
    omega, sigma = tr.recent_omega(2.0)
    assert omega == pytest.approx(0.0, abs=TT_ATOL)
    recent = late[late >= late[-1] - 2.0]
    S = float(np.sum((recent - recent.mean()) ** 2))
    assert sigma == pytest.approx(turntable.ANGLE_NOISE_FLOOR / (r * math.sqrt(S)), rel=1e-6)
    assert tr.omega > 0.5 * TT_OMEGA  # the 12 s fit lags
    assert tr.recent_omega(0.9 * turntable.MIN_SPAN_S) is None
    assert tr.recent_omega(turntable.MIN_SPAN_S + 0.15) is not None  # 0.6 s of samples


def test_turntable_recent_omega_takes_its_bounds_as_the_fit_does():
    """recent_omega counts, as the full fit does, a block whose samples span exactly MIN_SPAN_S
    as spanning it, and a sample exactly window_s before the newest as in its window."""
    from app.perception import turntable

    span = turntable.MIN_SPAN_S  # 0.5 s: exact in binary, as are the times below
    tr = TurntableTracker(TT_CENTRE, omega_prior=0.0)
    _track(tr, "a", 0.3, 0.24, [1.0, 1.0 + span])
    assert tr.fitted
    omega, _ = tr.recent_omega(10.0)
    assert omega == pytest.approx(TT_OMEGA, abs=TT_ATOL)
    tr = TurntableTracker(TT_CENTRE, omega_prior=0.0)
    _track(tr, "a", 0.3, 0.24, [1.0, 1.6, 2.0])
    # 1.0 is exactly 1 s before the newest: in, so the samples span 1 s (without it, 0.4 s)
    omega, _ = tr.recent_omega(1.0)
    assert omega == pytest.approx(TT_OMEGA, abs=TT_ATOL)


def test_turntable_recent_omega_needs_one_block_whose_own_samples_span_min_span_s():
    """Two blocks each seen for less than MIN_SPAN_S, one after the other, so that their
    samples together span more: no block's own samples give a speed, so recent_omega is None
    (and there is no fit)."""
    tr = TurntableTracker(TT_CENTRE, omega_prior=TT_OMEGA)
    _track(tr, "a", 0.3, 0.24, [0.0, 0.2])
    _track(tr, "b", 1.3, 0.24, [0.4, 0.6])
    assert not tr.fitted
    assert tr.recent_omega(10.0) is None


def test_turntable_centre_off_both_axes_is_what_angles_and_radii_are_taken_about():
    """A turntable centred off both axes (x too, unlike either team's): omega, the phase and
    the radius are the true ones about that centre, the prediction on the block's circle."""
    centre = (0.3, -0.8)
    tr = TurntableTracker(centre, omega_prior=0.0)
    for t in np.arange(0.0, 3.0, 0.1):
        tr.add("a", float(t), _ring_pose(0.7 + TT_OMEGA * t, 0.2, centre))
    assert tr.omega == pytest.approx(TT_OMEGA, abs=TT_ATOL)
    assert tr.phase("a") == pytest.approx(0.7, abs=1e-7)
    assert tr.radius("a") == pytest.approx(0.2, abs=TT_ATOL)
    T, _ = tr.predict("a", 8.0)
    np.testing.assert_allclose(T, _ring_pose(0.7 + TT_OMEGA * 8.0, 0.2, centre), atol=1e-7)


def test_turntable_takes_two_samples_of_a_block_at_the_same_time():
    """Samples must come in time order, not strictly: a second sample at the newest one's time
    is taken (the fit unchanged on exact samples); only an older one is refused."""
    tr = TurntableTracker(TT_CENTRE, omega_prior=0.0)
    times = np.arange(0.0, 3.0, 0.1)
    _track(tr, "a", 0.4, 0.24, times)
    t_last = float(times[-1])
    tr.add("a", t_last, _ring_pose(0.4 + TT_OMEGA * t_last, 0.24))
    assert tr.omega == pytest.approx(TT_OMEGA, abs=TT_ATOL)
    with pytest.raises(ValueError, match="older"):
        tr.add("a", t_last - 0.01, _ring_pose(0.4 + TT_OMEGA * t_last, 0.24))


def test_turntable_fit_s_noise_is_its_residual_over_the_degrees_of_freedom():
    """Samples off an exact line by a known pattern e orthogonal to it (so the fit is exact and
    e is its residual): the noise is sigma = r sqrt(sum e^2 / (n - blocks - 1)), omega's
    1-sigma sigma / (r sqrt(S)); with 4 samples (2 degrees of freedom) and with 3 (1)."""
    r = 0.24
    for pattern in ((1.0, -1.0, -1.0, 1.0), (1.0, -2.0, 1.0)):
        e = 0.01 * np.array(pattern)  # [rad], sums of e and of t e are 0
        times = np.arange(len(e), dtype=float)
        tr = TurntableTracker(TT_CENTRE, omega_prior=0.0)
        for t, ek in zip(times, e):
            tr.add("a", float(t), _ring_pose(0.3 + TT_OMEGA * t + ek, r))
        S = float(np.sum((times - times.mean()) ** 2))
        sigma = r * math.sqrt(float(np.sum(e**2)) / (len(e) - 2))
        assert tr.omega == pytest.approx(TT_OMEGA, abs=TT_ATOL)
        assert tr.omega_sigma == pytest.approx(sigma / (r * math.sqrt(S)), rel=1e-6), pattern


def test_turntable_block_older_than_the_window_is_turned_on_at_the_fitted_omega():
    """A block last seen before the window (so not in the fit) while another block's samples
    fit omega: it is turned on from its last sample at the fitted omega, not the prior, its
    angle variance (floor / r)^2 + dt^2 omega_sigma^2."""
    from app.perception import turntable

    tr = TurntableTracker(TT_CENTRE, omega_prior=0.0, window_s=2.0)
    tr.add("old", 0.5, _ring_pose(2.0 + TT_OMEGA * 0.5, 0.2))  # 2.4 s before the newest
    _track(tr, "a", 0.5, 0.24, np.arange(0.0, 3.0, 0.1))
    assert tr.omega == pytest.approx(TT_OMEGA, abs=TT_ATOL)
    assert tr.angle("old", 6.0) == pytest.approx(2.0 + TT_OMEGA * 6.0, abs=1e-8)
    var = (turntable.ANGLE_NOISE_FLOOR / 0.2) ** 2 + 5.5**2 * tr.omega_sigma**2
    T, sigma = tr.predict("old", 6.0)
    np.testing.assert_allclose(T, _ring_pose(2.0 + TT_OMEGA * 6.0, 0.2), atol=1e-8)
    assert sigma == pytest.approx(math.sqrt(turntable.RADIUS_NOISE_FLOOR**2 + 0.04 * var),
                                  rel=1e-6)


def test_turntable_before_a_fit_turns_the_newest_of_several_samples():
    """Three samples spanning less than MIN_SPAN_S of a block turning faster than the prior: no
    fit, so the block is turned on at the prior from its newest sample (not an earlier one),
    its angle variance (floor / r)^2 + dt^2 (prior / 10)^2 from that sample."""
    from app.perception import turntable

    prior, w, r = 0.05, 0.5, 0.2
    tr = TurntableTracker(TT_CENTRE, omega_prior=prior)
    _track(tr, "a", 1.0, r, [1.0, 1.2, 1.4], omega=w)
    assert not tr.fitted
    dt = 3.0 - 1.4
    assert tr.angle("a", 3.0) == pytest.approx(1.0 + w * 1.4 + prior * dt, abs=1e-9)
    var = (turntable.ANGLE_NOISE_FLOOR / r) ** 2 + dt * dt * (0.1 * prior) ** 2
    _, sigma = tr.predict("a", 3.0)
    assert sigma == pytest.approx(math.sqrt(turntable.RADIUS_NOISE_FLOOR**2 + r * r * var),
                                  rel=1e-9)


def test_turntable_prediction_is_on_the_mean_radius_its_sigma_holds_the_radius_spread():
    """Two samples of a block at radii 0.23 and 0.25 m (no fit yet): the prediction is on the
    circle of their mean radius, 0.24 m, at the predicted angle (turned like the block), and
    its 1-sigma is sqrt(std^2 + r^2 var) with the radii's std, 0.01 m (over the floor)."""
    from app.perception import turntable

    tr = TurntableTracker(TT_CENTRE, omega_prior=TT_OMEGA)
    tr.add("a", 1.0, _ring_pose(0.6 + TT_OMEGA * 1.0, 0.23))
    tr.add("a", 1.2, _ring_pose(0.6 + TT_OMEGA * 1.2, 0.25))
    assert not tr.fitted
    T, sigma = tr.predict("a", 3.0)
    np.testing.assert_allclose(T, _ring_pose(0.6 + TT_OMEGA * 3.0, 0.24), atol=1e-9)
    var = (turntable.ANGLE_NOISE_FLOOR / 0.25) ** 2 + 1.8**2 * (0.1 * TT_OMEGA) ** 2
    assert sigma == pytest.approx(math.sqrt(0.01**2 + 0.24**2 * var), rel=1e-9)
