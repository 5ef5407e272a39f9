"""Self-calibration of the wrist camera's mount: where to look from, and the looking.

The static blocks stand still on their platform: the wrist looks at them from several
orientations (wrist yaws about the vertical and tilts off it), each view's TCP pose known from
the measured joints. Perception (`calibration_view`, `calibrate`) solves the hand-eye problem
from those views and uses the estimate for all later frames. This module plans the view poses
(pure geometry) and runs them over the skills; it knows nothing of the simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from motion import grasp
from motion.trajectory import PLAN_ERRORS

SETTLE_S = 0.2  # [s] held still before each calibration frame (the arm's lag dies out)
TURNTABLE_FIRST_LIFT = 0.15  # [m] straight up after the views, when the turntable comes next


@dataclass(frozen=True)
class ViewPlan:
    """Where the calibration views are taken from."""

    target: tuple[float, float, float]  # [m] base frame, the point the camera looks at
    distance: float  # [m] camera to target along its axis
    yaws_deg: tuple[float, ...]  # [deg] wrist yaws (TCP x about the vertical)
    tilts_deg: tuple[tuple[float, float], ...]  # [deg] tilts about TCP x and TCP y
    far_distance: float = 0.0  # [m] every other yaw's views (the 1st, 3rd, ...) from here; 0: none

    def distance_of(self, i: int) -> float:
        """[m] the camera's distance to the target in the views of the i-th yaw (0-based)."""
        return self.far_distance if self.far_distance > 0 and i % 2 == 0 else self.distance


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def view_pose(target, distance: float, yaw: float, tilt_x: float, tilt_y: float,
              T_ee_camera: np.ndarray) -> np.ndarray:
    """(4, 4) TCP pose whose camera (mounted at T_ee_camera) looks along its axis at `target`
    from `distance` [m]: top-down turned by `yaw` [rad] about the vertical, then tilted by
    tilt_x, tilt_y [rad] about the TCP's own x and y axes."""
    R = grasp.rot_z(yaw) @ rot_x(math.pi) @ rot_x(tilt_x) @ rot_y(tilt_y)
    axis = R @ T_ee_camera[:3, 2]  # the camera's viewing direction in the base frame
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(target, float) - distance * axis - R @ T_ee_camera[:3, 3]
    return T


def view_poses(plan: ViewPlan, T_ee_camera: np.ndarray) -> list[np.ndarray]:
    """Every (yaw, tilt) combination's TCP pose, yaws outermost, each yaw's views from its
    distance."""
    return [view_pose(plan.target, plan.distance_of(i), math.radians(y), math.radians(tx),
                      math.radians(ty), T_ee_camera)
            for i, y in enumerate(plan.yaws_deg) for tx, ty in plan.tilts_deg]


def reachable_views(poses, ik, q_start: np.ndarray) -> list[np.ndarray]:
    """IK of the poses that are reachable, each seeded by the previous one (an order the arm
    can follow); unreachable poses are left out."""
    out, seed = [], np.asarray(q_start, float)
    for T in poses:
        try:
            q = ik(T, seed)
        except PLAN_ERRORS:
            continue
        out.append(q)
        seed = q
    return out


def take_views(skills, qs, deadline: float, settle_s: float = SETTLE_S) -> list:
    """Move to each configuration, hold still, and hand the frame and the measured joints to
    perception's `calibration_view`; returns the views (frames with no known tag are
    skipped). A move that cannot be planned is skipped; the deadline [s] is never passed."""
    views = []
    for q in qs:
        if skills.time() >= deadline:
            break
        try:
            skills.move_joints(q, deadline, "calibration view")
        except PLAN_ERRORS:
            continue
        skills.wait(settle_s, deadline)
        frame = skills.frame(deadline)  # the arm stands still: its joints now are the frame's
        view = skills.perception.calibration_view(frame, skills.robot.joint_state().q)
        if view is not None:
            views.append(view)
    return views


def view_plan(settings, yaw_step_deg: float | None = None) -> ViewPlan:
    """The views of the static platform from the settings' `calibration` group: wrist yaws
    every yaw_step_deg (the group's unless given), each straight down and tilted about TCP x
    and y."""
    cs, a = settings.calibration, settings.arena
    step = cs.yaw_step_deg if yaw_step_deg is None else yaw_step_deg
    mirror = a.mirror_y(settings.team)
    target = (a.static_platform_xy[0], a.static_platform_xy[1] * mirror,
              a.platform_height + a.block_size / 2)
    n = max(1, int(round(360.0 / step)))
    yaws = tuple(-180.0 + step * (i + 0.5) for i in range(n))
    t = cs.tilt_deg
    tilts = ((0.0, 0.0), (t, 0.0), (0.0, t)) if t > 0 else ((0.0, 0.0),)
    return ViewPlan(target, cs.view_distance, yaws, tilts, cs.far_view_distance)


def run_calibration(skills, settings, q_start: np.ndarray, deadline: float,
                    plan: ViewPlan | None = None):
    """The whole routine over the skills: plan the views (the settings' plan unless given)
    from the mount perception uses, take the reachable ones (within
    settings.calibration.budget_s and the deadline [s]) and solve. Returns (estimate or None,
    views taken, the error when it failed: "" otherwise); perception uses the estimate from
    then on."""
    cs, perception = settings.calibration, skills.perception
    deadline = min(deadline, skills.time() + cs.budget_s)
    poses = view_poses(plan or view_plan(settings), perception.T_ee_camera)
    qs = reachable_views(poses, skills.ik, q_start)
    views = take_views(skills, qs, deadline)
    try:
        return (perception.calibrate(views, cs.height_sigma, joint_sigma=cs.joint_sigma,
                                     focal_sigma=cs.focal_sigma), len(views), "")
    except Exception as err:  # noqa: BLE001 - a failed calibration leaves the mount as it was
        return None, len(views), f"{type(err).__name__}: {err}"


def calibrate(c) -> str:
    """The Calibrate state: views of the static blocks, the mount estimated from them and used
    from now on. Without online calibration (or a perception that cannot) it does nothing; a
    calibration that fails is recorded and the match goes on with the mount it had.

    When the strategy plays the turntable first (head to head), only the views of wrist yaws
    turntable_first_yaw_step_deg apart are taken, and the hand then lifts straight up: its
    time at the start is turntable time, and the other robot takes the blocks that pass
    meanwhile. (The plan's other views, taken at the turn to the static blocks, swung red's
    hand into its tall tower of dynamic blocks next to the static platform: 12 of 20 seeds.)"""
    sk, cs = c.skills, c.settings.calibration
    if not cs.online or not hasattr(sk.perception, "calibration_view"):
        return "ok"
    first = c.strategy.dynamic_first(c.bb)
    plan = view_plan(c.settings, cs.turntable_first_yaw_step_deg) if first else None
    t0 = sk.time()
    est, n, error = run_calibration(sk, c.settings, c.strategy.safe_pose(), c.deadline, plan)
    if first:
        # Up from the last (tilted) view: from there the joint move to the turntable dipped
        # blue's fingertips under the floor on every seed, and one back to the start pose
        # swept the hand through a static block.
        try:
            sk.lift(TURNTABLE_FIRST_LIFT, c.deadline)
        except PLAN_ERRORS:
            pass  # the next move, gated like any other
    c.bb.now = sk.time()
    if est is None:
        c.bb.fail(c.model.state, f"calibration failed ({n} views): {error}")
        c.bb.calibration = {"ok": False, "views": n, "reason": error}
    else:
        c.bb.calibration = {"ok": True, **est.as_dict(), "t_s": round(sk.time() - t0, 2)}
    c.bb.calibration["yaw_step_deg"] = (cs.turntable_first_yaw_step_deg if first
                                        else cs.yaw_step_deg)
    return "ok"
