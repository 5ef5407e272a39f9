"""Hand-eye self-calibration (app.perception.handeye, states.calibration) from synthetic views:
rendered tag images of resting blocks seen through a camera whose true mount differs from the
believed one, detected by the real detector."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from app.perception import handeye as handeye_fit, synth
from app.perception.detect import TagDetector
from app.perception.handeye import (
    CalibrationError, Prior, View, correction_of, handeye, mount_error, solve_mount,
    with_correction,
)
from app.perception.perception import Perception
from app.tags import tag_id
from motion import kinematics, panda
from settings.model import Settings
from states.calibration import ViewPlan, view_plan, view_poses

TRANSLATION_TOL_MM = 3.0  # [mm] the target
ROTATION_TOL_DEG = 0.5  # [deg]
REST_Z = 0.225  # [m] a static block's centre on the platform
PLATFORM = (0.562, -0.169)  # [m] red's static platform centre, robot-local
PLAN = ViewPlan((*PLATFORM, REST_Z), 0.32, (-150.0, -90.0, -30.0, 30.0, 90.0, 150.0),
                ((0.0, 0.0), (20.0, 0.0), (0.0, 20.0)))
# mount errors (translation [m], rotation vector [deg]) that are not the hardware profile's
CASES = [
    ((0.025, -0.025, 0.025), (2.0, -2.0, 2.0)),
    ((-0.025, 0.012, -0.018), (-1.5, 0.7, -2.0)),
    ((0.004, 0.021, -0.025), (0.3, 2.0, 1.1)),
]


def _blocks(rng: np.random.Generator) -> dict[int, np.ndarray]:
    out = {}
    for i, (dx, dy) in enumerate([(-1, -1), (-1, 1), (1, -1), (1, 1)]):
        xy = (PLATFORM[0] + 0.0635 * dx + rng.uniform(-0.0125, 0.0125),
              PLATFORM[1] + 0.0635 * dy + rng.uniform(-0.0125, 0.0125))
        out[4 + i] = synth.resting_pose(xy, rng.uniform(0, 2 * math.pi), int(rng.integers(0, 6)))
    return out


def _views(blocks, T_true, rng, T_believed=panda.T_EE_CAMERA, noise=2.0,
           tag_errors=None, joint_offsets=None, plan=PLAN, focal_error=0.0) -> list[View]:
    """Views from every reachable pose of `plan`: the image rendered through the true mount,
    the TCP pose from FK of the measured joints (what the robot knows; measured = true +
    joint_offsets [rad]); each view carries the published intrinsics, whose focal lengths are
    1 + focal_error times the true ones."""
    det, K = TagDetector(), synth.intrinsics()
    K_published = handeye_fit.focal_corrected(K, focal_error)
    views, q = [], panda.Q_NEUTRAL
    offsets = np.zeros(7) if joint_offsets is None else np.asarray(joint_offsets, float)
    for T in view_poses(plan, T_believed):
        try:
            q = kinematics.inverse(T, q)
        except kinematics.IKError:
            continue
        T_ee = kinematics.forward(q)
        tags = tuple(det.corners(synth.render(blocks, T_ee @ T_true, K, noise=noise, rng=rng,
                                              tag_errors=tag_errors)))
        if tags:
            q_measured = q + offsets
            views.append(View(kinematics.forward(q_measured), K_published, tags, q_measured))
    return views


def _priors(z=REST_Z, sigma=0.003):
    return {b: Prior((math.nan, math.nan, z), (math.inf, math.inf, sigma)) for b in range(4, 8)}


@pytest.mark.parametrize("translation, rotation_deg", CASES)
def test_calibration_recovers_a_known_mount_error(translation, rotation_deg):
    """From views of four resting blocks, a mount error within +/-25 mm and +/-2 deg per axis
    is recovered within 3 mm and 0.5 deg, starting from the nominal mount."""
    rng = np.random.default_rng(7)
    T_true = with_correction(panda.T_EE_CAMERA, translation, rotation_deg)
    views = _views(_blocks(rng), T_true, rng)
    assert len(views) >= 12, "most planned views are reachable and see the blocks"
    est = solve_mount(views, panda.T_EE_CAMERA, _priors())
    mm, deg = mount_error(est.T_ee_camera, T_true)
    before = mount_error(panda.T_EE_CAMERA, T_true)
    assert mm <= TRANSLATION_TOL_MM and deg <= ROTATION_TOL_DEG, (
        f"error {mm:.2f} mm {deg:.3f} deg (was {before[0]:.1f} mm {before[1]:.2f} deg)")
    assert est.residual_px < 1.0
    assert est.views == len(views)


def test_tags_glued_off_their_faces_centre_do_not_tilt_the_mount(monkeypatch):
    """Every tag printed 1 mm off its face's centre and turned 1.5 deg (each its own way, as a
    hand glues them): the fit's per-tag placements keep the mount within the target; with the
    placements held at zero, the same views tilt it past 0.5 deg."""
    rng = np.random.default_rng(2)
    translation, rotation = CASES[2]
    T_true = with_correction(panda.T_EE_CAMERA, translation, rotation)
    blocks = _blocks(rng)
    errors = {}
    for b in blocks:
        for f in range(6):
            a = rng.uniform(0, 2 * math.pi)
            errors[tag_id(b, f)] = (0.001 * math.cos(a), 0.001 * math.sin(a),
                                    math.radians(rng.choice([-1.5, 1.5])))
    views = _views(blocks, T_true, rng, tag_errors=errors)
    est = solve_mount(views, panda.T_EE_CAMERA, _priors())
    mm, deg = mount_error(est.T_ee_camera, T_true)
    assert mm <= TRANSLATION_TOL_MM and deg <= ROTATION_TOL_DEG, f"{mm:.2f} mm {deg:.3f} deg"
    assert 0.5 <= est.tag_offset_mm <= 3.0, "the fit found the tags' offsets"

    monkeypatch.setattr(handeye_fit, "TAG_PLACEMENT_M", 1e-7)
    monkeypatch.setattr(handeye_fit, "TAG_PLACEMENT_RAD", 1e-7)
    pinned = solve_mount(views, panda.T_EE_CAMERA, _priors())
    assert mount_error(pinned.T_ee_camera, T_true)[1] > ROTATION_TOL_DEG


JOINT_OFFSETS = np.array([0.6, 0.8, 2.2, 1.4, 1.5, -1.1, 0.4]) * 1e-3  # [rad] measured - true


def test_joint_encoder_offsets_are_fitted_with_the_mount():
    """Encoder offsets of a few mrad (each view's forward kinematics off by a different
    amount): fitting those of joints 2-6 with the mount keeps it within the target and finds
    them to 0.3 mrad; taking the joints as exact, the same views move the mount past 3 mm."""
    rng = np.random.default_rng(1)
    translation, rotation = CASES[1]
    T_true = with_correction(panda.T_EE_CAMERA, translation, rotation)
    views = _views(_blocks(rng), T_true, rng, joint_offsets=JOINT_OFFSETS)
    est = solve_mount(views, panda.T_EE_CAMERA, _priors(), fk=kinematics.forward,
                      joint_sigma=0.002)
    mm, deg = mount_error(est.T_ee_camera, T_true)
    assert mm <= TRANSLATION_TOL_MM and deg <= ROTATION_TOL_DEG, f"{mm:.2f} mm {deg:.3f} deg"
    fitted = np.array(est.joint_offsets_mrad)
    np.testing.assert_allclose(fitted[1:6], 1000 * JOINT_OFFSETS[1:6], atol=0.3)
    assert fitted[0] == 0.0 and fitted[6] == 0.0, "joints 1 and 7 are not observable"
    assert est.as_dict()["joint_offsets_mrad"] == [round(v, 3) for v in fitted]

    exact = solve_mount(views, panda.T_EE_CAMERA, _priors())
    assert mount_error(exact.T_ee_camera, T_true)[0] > TRANSLATION_TOL_MM
    assert exact.joint_offsets_mrad == (0.0,) * 7


FOCAL_ERROR = 0.01  # [1] published over true focal length - 1: the hardware profile's


def test_a_focal_length_error_is_fitted_from_views_at_two_distances():
    """The camera publishes focal lengths 1 % too long. Every other yaw's views 0.42 m away,
    fitting the focal length with the mount finds the true one within 0.3 % and the mount
    within 1 mm; taking the intrinsics as exact leaves the mount further off (here the tags'
    apparent scale takes most of the error; in the simulator, whose tilted views see the
    blocks' side tags, it cannot, and the mount moved 3-7 mm)."""
    rng = np.random.default_rng(5)
    T_true = with_correction(panda.T_EE_CAMERA, *CASES[0])
    blocks = _blocks(rng)
    two = ViewPlan(PLAN.target, PLAN.distance, PLAN.yaws_deg, PLAN.tilts_deg, far_distance=0.42)
    views = _views(blocks, T_true, rng, plan=two, focal_error=FOCAL_ERROR, noise=1.0)
    assert len(views) >= 12
    est = solve_mount(views, panda.T_EE_CAMERA, _priors(), focal_sigma=0.03)
    mm, deg = mount_error(est.T_ee_camera, T_true)
    assert mm <= 1.0 and deg <= ROTATION_TOL_DEG, f"{mm:.2f} mm {deg:.3f} deg"
    true_correction = 1.0 / (1.0 + FOCAL_ERROR) - 1.0
    assert abs(est.focal_correction - true_correction) <= 0.003, est.focal_correction
    assert est.as_dict()["focal_correction"] == round(est.focal_correction, 5)

    exact = solve_mount(views, panda.T_EE_CAMERA, _priors())
    assert exact.focal_correction == 0.0
    assert mount_error(exact.T_ee_camera, T_true)[0] > mm

    perception = Perception(Settings(team="red").arena, "red")  # red's blocks are 4-7
    fitted = perception.calibrate(views, 0.003, focal_sigma=0.03)
    assert perception.focal_correction == fitted.focal_correction != 0.0, "used from now on"


def test_the_focal_correction_is_applied_to_every_later_frame():
    """Perception uses the calibrated focal lengths: a frame's intrinsics, as perception
    detects with them, are the published ones times 1 + the correction (principal point
    kept); the settings' correction (from `python -m app calibrate`) is in use from the
    start."""
    s = Settings(team="red")
    s.calibration.focal_correction = -0.0099
    p = Perception.from_settings(s)
    K = synth.intrinsics()
    frame = synth.frame({}, np.eye(4))
    used = p.corrected(frame).K
    np.testing.assert_allclose(used[:2, :2], K[:2, :2] * (1 - 0.0099))
    np.testing.assert_allclose(used[:2, 2], K[:2, 2])
    assert Perception.from_settings(Settings(team="red")).corrected(frame) is frame


def test_every_other_yaw_views_from_the_far_distance():
    """The plan alternates its yaws' distances (0.42, 0.32, 0.42, ...), and the settings'
    far_view_distance 0 keeps every view at view_distance."""
    s = Settings(team="blue")
    plan = view_plan(s)
    assert plan.far_distance == s.calibration.far_view_distance > plan.distance
    target = np.array(plan.target)
    poses = view_poses(plan, panda.T_EE_CAMERA)
    n = len(plan.tilts_deg)
    for k, T in enumerate(poses):
        d = np.linalg.norm((T @ panda.T_EE_CAMERA)[:3, 3] - target)
        expected = plan.far_distance if (k // n) % 2 == 0 else plan.distance
        assert d == pytest.approx(expected, abs=1e-9)
    s.calibration.far_view_distance = 0.0
    flat = view_poses(view_plan(s), panda.T_EE_CAMERA)
    assert all(np.linalg.norm((T @ panda.T_EE_CAMERA)[:3, 3] - target) == pytest.approx(0.32)
               for T in flat)


def test_views_without_their_joints_take_the_kinematics_as_measured():
    """A view that does not carry its joints (another backend's frames): no offset is fitted,
    and the estimate is the one without `fk`."""
    rng = np.random.default_rng(4)
    T_true = with_correction(panda.T_EE_CAMERA, *CASES[2])
    views = [View(v.T_base_ee, v.K, v.tags) for v in _views(_blocks(rng), T_true, rng)]
    est = solve_mount(views, panda.T_EE_CAMERA, _priors(), fk=kinematics.forward,
                      joint_sigma=0.002)
    plain = solve_mount(views, panda.T_EE_CAMERA, _priors())
    assert est.joint_offsets_mrad == (0.0,) * 7
    np.testing.assert_allclose(est.T_ee_camera, plain.T_ee_camera, atol=1e-12)


def test_a_wrong_platform_height_costs_little():
    """The resting height is only a prior: a platform 3 mm higher than believed (the hardware
    profile's height error) still leaves the mount within the target, since the tilted views
    observe z."""
    rng = np.random.default_rng(3)
    translation, rotation = CASES[1]
    T_true = with_correction(panda.T_EE_CAMERA, translation, rotation)
    blocks = _blocks(rng)
    for T in blocks.values():
        T[2, 3] += 0.003
    est = solve_mount(_views(blocks, T_true, rng), panda.T_EE_CAMERA, _priors())
    mm, deg = mount_error(est.T_ee_camera, T_true)
    assert mm <= TRANSLATION_TOL_MM and deg <= ROTATION_TOL_DEG, f"{mm:.2f} mm {deg:.3f} deg"


def test_a_spurious_tag_is_dropped():
    """A tag of a known block drawn where it is not (a false detection) in a few views does
    not spoil the estimate: it is dropped as an outlier."""
    rng = np.random.default_rng(5)
    translation, rotation = CASES[0]
    T_true = with_correction(panda.T_EE_CAMERA, translation, rotation)
    views = _views(_blocks(rng), T_true, rng)
    ghost = np.array([[300.0, 200.0], [340.0, 200.0], [340.0, 240.0], [300.0, 240.0]])
    spoiled = [View(v.T_base_ee, v.K, v.tags + ((6 * 5 + 1, ghost),)) if i % 5 == 0 else v
               for i, v in enumerate(views)]
    est = solve_mount(spoiled, panda.T_EE_CAMERA, _priors())
    mm, deg = mount_error(est.T_ee_camera, T_true)
    assert est.dropped >= 1
    assert mm <= TRANSLATION_TOL_MM and deg <= ROTATION_TOL_DEG, f"{mm:.2f} mm {deg:.3f} deg"


def test_opencv_handeye_alone_is_close_but_the_fit_is_closer():
    """cv2.calibrateHandEye's estimate (the fit's start) is within a few mm; the joint fit
    improves on it (the figures behind using both)."""
    rng = np.random.default_rng(11)
    translation, rotation = CASES[2]
    T_true = with_correction(panda.T_EE_CAMERA, translation, rotation)
    views = _views(_blocks(rng), T_true, rng)
    T_he = handeye(views, set(range(4, 8)), 0.03773, 0.05)
    est = solve_mount(views, panda.T_EE_CAMERA, _priors())
    he_mm, _ = mount_error(T_he, T_true)
    fit_mm, _ = mount_error(est.T_ee_camera, T_true)
    assert he_mm < 10.0
    assert fit_mm < he_mm


def test_too_few_views_is_an_error():
    """Fewer than four views of a known block cannot calibrate: CalibrationError says so."""
    rng = np.random.default_rng(1)
    views = _views(_blocks(rng), panda.T_EE_CAMERA, rng)[:3]
    with pytest.raises(CalibrationError, match="views"):
        solve_mount(views, panda.T_EE_CAMERA, _priors())


def test_correction_round_trip():
    """correction_of inverts with_correction (the settings file's numbers give the mount)."""
    T = with_correction(panda.T_EE_CAMERA, (0.01, -0.02, 0.003), (1.0, -0.5, 2.0))
    t, w = correction_of(T, panda.T_EE_CAMERA)
    np.testing.assert_allclose(t, (0.01, -0.02, 0.003), atol=1e-12)
    np.testing.assert_allclose(w, (1.0, -0.5, 2.0), atol=1e-9)


ERROR_ATOL_MM = 1e-9  # [mm] computed mount errors vs the ones built in
ERROR_ATOL_DEG = 1e-5  # [deg] acos near 1 keeps about half the digits (1e-6 deg at 0)
MOUNT_RPY_DEG = (10.0, -20.0, 30.0)  # a believed mount's orientation, R = Rz Ry Rx
MOUNT_XYZ = (0.05, 0.0, -0.06)  # [m] its position in the TCP frame


def _turn(axis, deg: float) -> np.ndarray:
    """(3, 3) the rotation by deg about axis."""
    w = np.asarray(axis, float)
    return cv2.Rodrigues(w / np.linalg.norm(w) * math.radians(deg))[0]


@pytest.mark.parametrize("shift_mm, axis, deg", [
    ((0.0, 0.0, 0.0), (1, 0, 0), 0.0),
    ((3.0, -4.0, 12.0), (1, 2, -2), 2.0),
    ((0.0, 0.0, 0.5), (0, 1, 0), 0.01),
    ((-20.0, 0.0, 0.0), (0, 0, 1), 90.0),
    ((0.0, 0.0, 0.0), (-3, -1, 0), 180.0),  # the cosine rounds below -1
    ((1.0, 0.0, 0.0), (2, -2, 3), 5e-8),  # and above 1
])  # fmt: skip
def test_mount_error_is_the_shift_and_the_turn_between_two_mounts(shift_mm, axis, deg):
    """A mount shifted by a known vector and turned by a known angle about any axis (in the
    TCP frame or its own) reads as that shift's length [mm] and that angle [deg], both ways
    round, also where the angle's cosine rounds past -1 (at 180 deg) or past 1 (a turn of
    5e-8 deg)."""
    T_true = with_correction(panda.T_EE_CAMERA, (0.01, -0.02, 0.003), (1.0, -0.5, 2.0))
    R = _turn(axis, deg)
    for rotated in (R @ T_true[:3, :3], T_true[:3, :3] @ R):
        T = np.array(T_true)
        T[:3, :3] = rotated
        T[:3, 3] += np.asarray(shift_mm) / 1000.0
        for a, b in ((T, T_true), (T_true, T)):
            mm, turned = mount_error(a, b)
            assert mm == pytest.approx(math.hypot(*shift_mm), abs=ERROR_ATOL_MM), shift_mm
            assert turned == pytest.approx(deg, abs=ERROR_ATOL_DEG), (axis, deg)


def test_the_run_report_calibration_error_is_the_mount_error_against_the_true_mount():
    """The report's `error_vs_true` of a calibration 13 mm (3, -4, 12) and 1.5 deg of yaw off
    the true mount reads 13.0 mm and 1.5 deg; a failed calibration, or one without the truth
    (hardware), is reported as recorded."""
    from app.match.report import calibration_report

    T_true = np.eye(4)
    T_true[:3, :3] = handeye_fit.from_rpy_deg(MOUNT_RPY_DEG)
    T_true[:3, 3] = MOUNT_XYZ
    roll, pitch, yaw = MOUNT_RPY_DEG
    record = {"ok": True, "rpy_deg": [roll, pitch, yaw + 1.5],  # yaw outermost: 1.5 deg about z
              "translation_m": list(np.add(MOUNT_XYZ, (0.003, -0.004, 0.012)))}
    out = calibration_report(record, T_true)
    assert out["error_vs_true"] == {"translation_mm": 13.0, "rotation_deg": 1.5}, out
    assert {k: out[k] for k in record} == record
    assert calibration_report(record, None) == record
    failed = {"ok": False, "reason": "too few views"}
    assert calibration_report(failed, T_true) == failed
    assert calibration_report(None, T_true) is None


def test_perception_uses_the_calibrated_mount():
    """After calibrating, Perception places a block where it is, not where the wrong believed
    mount would put it; before, it is off by about the mount error."""
    rng = np.random.default_rng(2)
    translation, rotation = (0.02, -0.015, 0.01), (0.5, -0.5, 1.0)
    T_true = with_correction(panda.T_EE_CAMERA, translation, rotation)
    blocks = _blocks(rng)
    s = Settings(team="red")
    p = Perception.from_settings(s)
    views = []
    q = panda.Q_NEUTRAL
    det_frames = []
    for T in view_poses(view_plan(s), p.T_ee_camera):
        try:
            q = kinematics.inverse(T, q)
        except kinematics.IKError:
            continue
        T_ee = kinematics.forward(q)
        fr = synth.frame(blocks, T_ee @ T_true, noise=2.0, rng=rng)
        believed = type(fr)(fr.image, fr.K, T_ee @ p.T_ee_camera_believed, fr.t)
        det_frames.append(believed)
        v = p.calibration_view(believed)
        if v is not None:
            views.append(v)

    def worst_error(perception) -> float:
        worst = 0.0
        for fr in det_frames[:2]:
            for d in perception.update(fr):
                worst = max(worst, float(np.linalg.norm(d.T_base_block[:2, 3]
                                                        - blocks[d.block][:2, 3])))
        return worst

    before = worst_error(Perception.from_settings(s))
    est = p.calibrate(views, height_sigma=0.003)
    assert est.views >= 12
    after = worst_error(p)
    assert before > 0.01, f"uncalibrated error {before * 1000:.1f} mm"
    assert after < 0.002, f"calibrated error {after * 1000:.2f} mm"


# -- the Calibrate state over the scripted fakes ------------------------------------------
from test_machine import TURNTABLE_XY, ring_block  # noqa: E402
from test_skills import FakePerception, FakeRobot, FakeWorld, block_pose  # noqa: E402

from states.controller import run_match  # noqa: E402
from states.skills import Skills  # noqa: E402
from states.strategies import get_strategy  # noqa: E402

STATIC_XY = (0.562, 0.169)  # [m] blue static platform centre, robot-local
AIM_TOL = 0.005  # [m] a calibration view's camera axis passes this close to the target


class _Estimate:
    def __init__(self, T, views=0):
        self.T_ee_camera, self.views = T, views

    def as_dict(self):
        return {"translation_m": self.T_ee_camera[:3, 3].tolist(), "views": self.views}


class CalibratingPerception(FakePerception):
    """Test double: records the calibration views' camera poses; `calibrate` returns a fixed
    estimate, or raises when told to."""

    def __init__(self, world, fail=False):
        super().__init__(world)
        self.T_ee_camera = panda.T_EE_CAMERA.copy()
        self.views: list[np.ndarray] = []
        self.calls = 0
        self.sizes: list[int] = []  # views per calibrate call
        self.joint_sigmas: list[float] = []  # [rad] the joint-offset prior per calibrate call
        self.joints: list = []  # the measured joints handed over with each view
        self.fail = fail

    def calibration_view(self, frame, q=None):
        self.views.append(frame.T_base_camera)
        self.joints.append(q)
        return frame.T_base_camera

    def calibrate(self, views, height_sigma, extra=None, joint_sigma=0.0, focal_sigma=0.0):
        self.calls += 1
        self.joint_sigmas.append(joint_sigma)
        self.sizes.append(len(views))
        if self.fail:
            raise RuntimeError("no block seen")
        return _Estimate(self.T_ee_camera, len(views))


def _play(perception_fail=False, online=True):
    s = Settings(team="blue")
    s.strategy.static_only = True
    s.calibration.online = online
    world = FakeWorld({"cube0_static": block_pose(*STATIC_XY)})
    perception = CalibratingPerception(world, perception_fail)
    result = run_match(FakeRobot(world), perception, s, get_strategy("seed")(s), 240.0)
    return result, perception, s


def test_calibrate_state_views_the_static_platform_from_many_orientations():
    """The match starts in Calibrate: the camera looks at the static platform from every
    reachable planned view (several wrist yaws, tilted and not), each view handed over with
    the joints it was taken at, the estimate (with the settings' joint-offset prior) is
    recorded, and the static phase then stacks the block."""
    result, perception, s = _play()
    assert result.transitions[0]["dest"] == "Calibrate"
    assert result.transitions[1]["source"] == "Calibrate"
    assert perception.calls == 1
    assert len(perception.views) >= 12
    target = np.array(view_plan(s).target)
    yaws = set()
    for T in perception.views:
        to_target = target - T[:3, 3]
        off_axis = np.linalg.norm(to_target - (to_target @ T[:3, 2]) * T[:3, 2])
        assert off_axis < AIM_TOL, f"camera axis misses the target by {off_axis * 1000:.1f} mm"
        yaws.add(round(math.degrees(math.atan2(T[1, 0], T[0, 0]))))
    assert len(yaws) >= 6, yaws
    for T, q in zip(perception.views, perception.joints):  # each view with its own joints
        assert q is not None
        assert np.allclose(kinematics.forward(q) @ panda.T_EE_CAMERA, T, atol=1e-9)
    assert perception.joint_sigmas == [s.calibration.joint_sigma]
    assert result.blackboard.calibration["ok"] is True
    assert result.stacked["static"] == 1


def _yaw_deg(T) -> int:
    """[deg] a camera pose's turn about the vertical, in [0, 360)."""
    return round(math.degrees(math.atan2(T[1, 0], T[0, 0]))) % 360


def test_turntable_first_the_calibration_takes_only_the_views_of_its_first_yaws(monkeypatch):
    """`tower` playing the turntable first: Calibrate takes only the views of the wrist yaws
    turntable_first_yaw_step_deg (180) apart (5-6 of the plan's 18), solves from them and
    lifts the hand straight up before the move to the turntable (from a tilted view that joint
    move dipped the fingertips under the floor); the turn to the static blocks takes no more
    views. Alone (static first) the whole plan is viewed."""
    moves: list[tuple[str, float]] = []  # (label, TCP z at its start)
    for meth in ("move_line", "move_joints"):
        orig = getattr(Skills, meth)

        def wrapped(self, goal, deadline, what="", _orig=orig):
            moves.append((what, float(kinematics.forward(self.q())[2, 3])))
            return _orig(self, goal, deadline, what)

        monkeypatch.setattr(Skills, meth, wrapped)
    s = Settings(team="blue")
    s.strategy.static_only = False
    s.match.duration_s = 200.0
    s.strategy.params.update({"dynamic_first": "always", "dynamic_first_idle_s": 10.0})
    world = FakeWorld({"cube0_static": block_pose(*STATIC_XY), "cube8_dynamic": ring_block(-70.0)},
                      turntable_xy=TURNTABLE_XY)
    perception = CalibratingPerception(world)
    result = run_match(FakeRobot(world), perception, s, get_strategy("tower")(s), 200.0)
    edges = [(r["source"], r["trigger"], r["dest"]) for r in result.transitions]
    assert edges[:3] == [("Idle", "start", "Calibrate"), ("Calibrate", "ok", "Static_Scan"),
                         ("Static_Scan", "cleared", "Dynamic_DynamicWait")]
    assert ("Dynamic_DynamicWait", "cleared", "Static_Scan") in edges
    assert result.blackboard.tower_blocks == ["cube8_dynamic", "cube0_static"]
    assert perception.calls == 1 and perception.sizes == [len(perception.views)]
    yaws = {_yaw_deg(T) for T in perception.views}
    assert len(yaws) == 2 and max(yaws) - min(yaws) == 180  # TCP yaws -90 and +90 deg
    assert 4 <= len(perception.views) <= 6
    labels = [w for w, _ in moves]
    to_turntable = labels.index("to the turntable watching pose")
    assert labels[:to_turntable] == ["calibration view"] * (to_turntable - 1) + ["lift"]
    z_view, z_up = moves[to_turntable - 1][1], moves[to_turntable][1]
    assert z_up - z_view == pytest.approx(0.15, abs=1e-3)
    assert labels.count("calibration view") == len(perception.views)
    record = result.blackboard.calibration
    assert record["ok"] is True and record["views"] == len(perception.views)
    assert record["yaw_step_deg"] == 180.0

    alone, perception, _ = _play()
    assert alone.blackboard.calibration["yaw_step_deg"] == 60.0
    assert len({_yaw_deg(T) for T in perception.views}) == 6


def test_failed_calibration_is_recorded_and_the_match_goes_on():
    """A calibration that cannot solve leaves a failure and the mount as it was; the block is
    still stacked."""
    result, perception, _ = _play(perception_fail=True)
    assert perception.calls == 1
    assert result.blackboard.calibration["ok"] is False
    assert any("calibration failed" in f["reason"] for f in result.failures)
    assert result.stacked["static"] == 1


def test_no_online_calibration_when_turned_off():
    """With calibration.online = false the Calibrate state moves nothing and takes no view."""
    result, perception, _ = _play(online=False)
    assert perception.calls == 0 and not perception.views
    assert result.blackboard.calibration is None
    assert result.stacked["static"] == 1


@pytest.mark.slow
def test_calibrate_command_finds_the_true_mount_from_a_wrong_belief(tmp_path):
    """`python -m app calibrate` in the simulator, the controller's mount off by an error that
    is not the hardware profile's (20, -15, 12 mm; 1.5, -1, 2 deg): the settings file it writes
    puts the mount back within 3 mm and 0.5 deg of the truth, and a match reads that file."""
    from test_cli import _run

    out = tmp_path / "mount.toml"
    done = _run("calibrate", "--team", "blue", "--seed", "4",
                "--set", "calibration.translation=[0.020, -0.015, 0.012]",
                "--set", "calibration.rotation_deg=[1.5, -1.0, 2.0]", "--out", str(out),
                timeout=240)
    assert done.returncode == 0, done.stderr
    assert "views" in done.stdout and "residual" in done.stdout
    import tomllib

    cal = tomllib.loads(out.read_text())["calibration"]
    T = with_correction(panda.T_EE_CAMERA, cal["translation"], cal["rotation_deg"])
    mm, deg = mount_error(T, panda.T_EE_CAMERA)  # the simulator's true mount: the nominal one
    assert mm <= TRANSLATION_TOL_MM and deg <= ROTATION_TOL_DEG, (mm, deg, done.stdout)
    shown = _run("settings", "--config", str(out), "--format", "json")
    assert shown.returncode == 0, shown.stderr
