"""The concrete actions of a match over the Robot protocol, motion planning and perception.

Every motion is planned from the measured configuration (`plan_joint` or `plan_line`), checked
(`validate`: limits and the safety floor) and then executed with a deadline in backend time.
A motion that stops early (deadline, contact) raises SkillError; planning failures raise the
motion package's IKError / TrajectoryError, which the controller maps to outcomes.
"""

from __future__ import annotations

import hashlib
from typing import Protocol

import numpy as np

from states.robot import (ArmStopped, CameraFrame, CameraUnavailable, ExecResult, GripperState,
                          Robot)
from motion import kinematics, panda
from motion import trajectory as traj
from settings.model import RobotSettings, SafetySettings, ToleranceSettings
from states.blackboard import Detection

NOOP_JOINT_TOL = 1e-4  # [rad] a joint goal this close to the measured q needs no motion
NOOP_LINE_TOL = 1e-4  # [m] a line goal this close to the measured TCP needs no motion
NOOP_ROT_TOL = 1e-3  # [rad] and this close in orientation
OPEN_WIDTH = panda.GRIPPER_MAX_WIDTH  # [m] fully open
CLOSE_WIDTH = 0.0  # [m] commanded when grasping (the fingers stop at the block)
RELEASED_WIDTH = 0.07  # [m] fingers at least this open after a release
GRIPPER_SETTLE_S = 0.3  # [s] allowance for the fingers to settle, beyond width / speed
STOPPED = "protective stop"  # the ExecResult reason of an arm held by a protective stop
ENABLE_RETRY_S = 0.5  # [s] between attempts to re-enable a stopped arm
ARM_PROBE_LIFT = 0.02  # [m] the motion that tells a re-enabled arm moves again (the lab's
#                        stream watch cannot tell a 2 mm move that did not happen)
CAMERA_RETRY_S = 0.05  # [s] between requests while the camera gives no fresh frame
CAMERA_NOTICE_S = 0.25  # [s] no fresh frame this long is a camera fault, not a frame's wait
CAMERA_WAIT_S = 2.0  # [s] a look without a deadline waits this long for a fresh frame
MOVED_M = 1e-3  # [m] the camera moved between two frames: their pixels cannot be the same
MOVED_RAD = 3e-3  # [rad] ... or turned this much


class SkillError(RuntimeError):
    """An action could not be carried out on the robot (the message says why)."""


class LateError(SkillError):
    """A timed motion could not end in time; nothing moved."""


class CameraStale(SkillError):
    """No fresh camera frame came before the look's deadline (a frozen or dark camera)."""


def stale_reason(frame: CameraFrame, last: tuple | None, digest: bytes | None = None
                 ) -> str | None:
    """Why `frame` is no new view, or None. `last`: the previous fresh frame's (stamp, pixel
    digest, camera pose, it saw a moving block). A frame is stale when its stamp is not newer
    (a driver handing the last frame again) or when its pixels are the same bytes as the last
    frame's although the camera moved or the last frame showed a turntable block (old pixels
    under a new stamp: a real sensor's noise never repeats, and a scene that moves cannot)."""
    if last is None:
        return None
    t, _, T, moving = last
    if frame.t <= t:
        return "the same stamp again"
    if (digest or _digest(frame.image)) != last[1]:
        return None
    dp = float(np.linalg.norm(frame.T_base_camera[:3, 3] - T[:3, 3]))
    cos = (np.trace(T[:3, :3].T @ frame.T_base_camera[:3, :3]) - 1) / 2
    turned = float(np.arccos(np.clip(cos, -1.0, 1.0)))
    if dp > MOVED_M or turned > MOVED_RAD:
        return "the same pixels from a camera that moved"
    if moving:
        return "the same pixels of a moving scene"
    return None


def _digest(image: np.ndarray) -> bytes:
    return hashlib.blake2b(np.ascontiguousarray(image).data, digest_size=16).digest()


class PerceptionLike(Protocol):
    """What the skills need from app.perception.Perception."""

    def update(self, frame: CameraFrame) -> list[Detection]: ...

    def blocks(self, now: float | None = None) -> dict[str, Detection]: ...


class Skills:
    """Actions over one robot and one perception, with the match's settings groups."""

    def __init__(
        self,
        robot: Robot,
        perception: PerceptionLike,
        robot_settings: RobotSettings,
        safety: SafetySettings,
        tolerances: ToleranceSettings,
    ):
        self.robot = robot
        self.perception = perception
        self.rs = robot_settings
        self.safety = safety
        self.tol = tolerances
        rs = robot_settings
        self.limits = traj.Limits.scaled(rs.velocity_scale, rs.acceleration_scale, rs.jerk_scale)
        self.dt = 1.0 / robot_settings.control_hz  # [s]
        self.notices: list[dict] = []  # what went wrong in the world, as the skills saw it
        self.arm_stopped = False  # a motion met a stop and none has moved since
        self._last_frame: tuple | None = None  # stale_reason's memory of the last fresh frame
        self._camera_bad = False  # the camera is noted as giving no fresh frames
        self._stale_since: float | None = None  # [s] since when it has given none
        self._digest = b""  # the pixel digest of the frame `frame` returned last

    def note(self, what: str, detail: str, recovered: bool = False) -> None:
        """Record something the robot noticed about the world (for the report's `faults`):
        `what` is the part (camera, arm, tower, grasp, block, clock, turntable); `recovered`
        marks it working again."""
        self.notices.append({"t": round(self.time(), 3), "what": what, "detail": detail,
                             "recovered": recovered})

    # -- reading --------------------------------------------------------------------------
    def time(self) -> float:
        """[s] backend time."""
        return self.robot.time()

    def q(self) -> np.ndarray:
        """(7,) [rad] measured joint positions."""
        return np.asarray(self.robot.joint_state().q, dtype=float)

    def holding(self, state: GripperState | None = None) -> bool:
        """True when the finger opening says a block is between them."""
        w = (state or self.robot.gripper_state()).width
        return self.tol.grasp_width_min <= w <= self.tol.grasp_width_max

    # -- planning (pure, no motion) -------------------------------------------------------
    def ik(self, T_base_tcp: np.ndarray, seed) -> np.ndarray:
        """(7,) [rad] joints reaching a TCP pose, within the limits less the safety margin."""
        return kinematics.inverse(
            T_base_tcp, seed, margin=self.safety.joint_margin,
            pos_tol=self.tol.ik_position, rot_tol=self.tol.ik_rotation,
        )  # fmt: skip

    def joint_duration(self, q0, q1) -> float:
        """[s] duration of the joint move q0 -> q1 at the match's limits."""
        return traj.plan_joint(q0, q1, self.limits, self.dt).duration

    def line_duration(self, q0, T_goal: np.ndarray) -> float:
        """[s] duration of the straight TCP line from q0 to T_goal at the match's limits."""
        return self._plan_line(np.asarray(q0, dtype=float), T_goal).duration

    def _plan_line(self, q0: np.ndarray, T_goal: np.ndarray) -> traj.Trajectory:
        return traj.plan_line(
            q0, T_goal, self.limits, self.dt, self.tol.line_deviation,
            margin=self.safety.joint_margin,
        )  # fmt: skip

    def gripper_duration(self) -> float:
        """[s] a full open or close of the fingers, settling included."""
        return OPEN_WIDTH / self.rs.gripper_speed + GRIPPER_SETTLE_S

    # -- motion ---------------------------------------------------------------------------
    def _run(self, trajectory: traj.Trajectory, deadline: float, what: str) -> ExecResult:
        traj.validate(trajectory, self.limits, self.safety.floor_z, self.safety.joint_margin)
        try:
            result = self.robot.execute(trajectory, deadline=deadline)
        except ArmStopped as exc:  # the lab's adapter: held, enable_robot() already called
            self._arm_stopped(f"{what}: {exc}")
            raise
        if result.ok:
            if self.arm_stopped:
                self.arm_stopped = False
                self.note("arm", "moving again", recovered=True)
            return result
        if result.reason == STOPPED:
            self._arm_stopped(f"{what}: {STOPPED}")
            self.reenable(deadline)
        raise SkillError(f"{what} stopped: {result.reason} at t={result.t:.2f} s")

    def _arm_stopped(self, why: str) -> None:
        if not self.arm_stopped:
            self.note("arm", why)
        self.arm_stopped = True

    def wait_for_arm(self, deadline: float) -> bool:
        """After a stop: re-enable the arm and try a 2 cm lift, every ENABLE_RETRY_S until it
        moves or the deadline; whether it moves (a stop that lasts must not use up Recover's
        tries in a second). Without a stop, True at once."""
        while self.arm_stopped:
            try:
                if self.robot.enable():
                    self.lift(ARM_PROBE_LIFT, deadline)  # clears arm_stopped when it moves
                    continue
            except (SkillError, ArmStopped, traj.TrajectoryError, kinematics.IKError):
                pass
            if self.time() + ENABLE_RETRY_S > deadline:
                return False
            self.robot.wait(ENABLE_RETRY_S)
        return True

    def reenable(self, deadline: float) -> bool:
        """Re-enable an arm held by a protective stop, retrying every ENABLE_RETRY_S until
        the deadline; whether it is enabled."""
        while True:
            if self.robot.enable():
                self.note("arm", "re-enabled", recovered=True)
                return True
            if self.time() + ENABLE_RETRY_S > deadline:
                return False
            self.robot.wait(ENABLE_RETRY_S)

    def move_joints(self, q_goal, deadline: float, what: str = "joint move") -> float:
        """Joint-space move from the measured q to q_goal; returns its planned duration [s]."""
        q0, q1 = self.q(), np.asarray(q_goal, dtype=float)
        if np.max(np.abs(q1 - q0)) < NOOP_JOINT_TOL:
            return 0.0
        trajectory = traj.plan_joint(q0, q1, self.limits, self.dt)
        self._run(trajectory, deadline, what)
        return trajectory.duration

    def move_line(self, T_goal: np.ndarray, deadline: float, what: str = "line") -> float:
        """Straight TCP line from the measured pose to T_goal; returns its duration [s]."""
        q0 = self.q()
        dp, dr = kinematics.pose_error(kinematics.forward(q0), T_goal)
        if dp < NOOP_LINE_TOL and dr < NOOP_ROT_TOL:
            return 0.0
        trajectory = self._plan_line(q0, T_goal)
        self._run(trajectory, deadline, what)
        return trajectory.duration

    def move_line_at(self, T_goal: np.ndarray, t_end: float, deadline: float,
                     what: str = "timed line", late_tol: float = 0.1) -> float:
        """Straight TCP line from the measured pose that ends at T_goal at backend time t_end
        [s]: planned first, started after waiting out the difference. Raises SkillError when
        it could only end more than late_tol [s] late, or after the deadline."""
        trajectory = self._plan_line(self.q(), T_goal)
        start = t_end - trajectory.duration
        now = self.time()
        if now > start + late_tol:
            raise LateError(f"{what} would end {now - start:.2f} s late (t_end {t_end:.2f} s)")
        if t_end > deadline:
            raise LateError(f"{what} would end at {t_end:.2f} s, after the deadline "
                            f"{deadline:.2f} s")
        self.wait(start - now, deadline)
        self._run(trajectory, deadline, what)
        return trajectory.duration

    def lift(self, dz: float, deadline: float) -> float:
        """Straight up by dz [m] from the measured TCP pose."""
        T = kinematics.forward(self.q())
        T[2, 3] += dz
        return self.move_line(T, deadline, "lift")

    # -- gripper --------------------------------------------------------------------------
    def open(self, deadline: float) -> GripperState:
        return self.robot.gripper(OPEN_WIDTH, self.rs.gripper_force, deadline)

    def close(self, deadline: float) -> GripperState:
        return self.robot.gripper(CLOSE_WIDTH, self.rs.gripper_force, deadline)

    def released(self, state: GripperState) -> bool:
        """True when the fingers opened enough to have let go."""
        return state.width >= RELEASED_WIDTH

    # -- seeing and waiting ---------------------------------------------------------------
    def frame(self, deadline: float | None = None) -> CameraFrame:
        """A fresh camera frame (see stale_reason): a stale or missing one is noted and asked
        again every CAMERA_RETRY_S until `deadline` (default CAMERA_WAIT_S from now); then
        CameraStale. A stale frame never reaches perception."""
        give_up = self.time() + CAMERA_WAIT_S if deadline is None else deadline
        while True:
            asked = self.time()
            try:
                frame = self.robot.camera()
                self._digest = _digest(frame.image)
                why = stale_reason(frame, self._last_frame, self._digest)
            except CameraUnavailable as exc:
                frame, why = None, f"no frame ({exc})"
            if why is None:
                if self._camera_bad:
                    self.note("camera", "fresh frames again", recovered=True)
                    self._camera_bad = False
                self._stale_since = None
                return frame
            now = self.time()
            if self._stale_since is None:  # kept across looks: a look that could not wait
                self._stale_since = asked  # starts it, the next one notices
            # no frame at all within the camera's timeout is a fault at once; an old one only
            # once no new one came for CAMERA_NOTICE_S
            if not self._camera_bad and (frame is None
                                         or now - self._stale_since >= CAMERA_NOTICE_S):
                self.note("camera", why)  # a camera at 30 fps gives a new frame in 33 ms
                self._camera_bad = True
            if now + CAMERA_RETRY_S > give_up:
                raise CameraStale(f"camera: {why}, no fresh frame by t={give_up:.2f} s")
            self.robot.wait(CAMERA_RETRY_S)

    def look(self, deadline: float | None = None) -> list[Detection]:
        """One fresh camera frame (`frame`) into perception; this frame's detections."""
        frame = self.frame(deadline)
        seen = self.perception.update(frame)
        moving = any(getattr(d, "kind", "") == "dynamic" for d in seen)
        self._last_frame = (frame.t, self._digest, frame.T_base_camera, moving)
        return seen

    def scan(self, poses, frames: int, deadline: float) -> dict[str, Detection]:
        """Camera frames from each scan pose into perception; its confirmed blocks afterwards."""
        for q in poses:
            self.move_joints(q, deadline, "scan move")
            for _ in range(frames):
                if self.time() >= deadline:
                    raise SkillError(f"scan passed its deadline t={deadline:.2f} s")
                self.look(deadline)
        return self.perception.blocks(self.time())

    def watch(self, frames: int, interval_s: float, deadline: float) -> dict[str, Detection]:
        """`frames` camera frames from where the arm is, interval_s [s] apart (a moving block
        gets tracked); the confirmed blocks afterwards."""
        for i in range(frames):
            if self.time() >= deadline:
                raise SkillError(f"watching passed its deadline t={deadline:.2f} s")
            if i:
                self.wait(interval_s, deadline)
            self.look(deadline)
        return self.perception.blocks(self.time())

    def wait_until(self, t: float, deadline: float) -> None:
        """Hold still until backend time t [s], but not past the deadline."""
        self.wait(t - self.time(), deadline)

    def wait(self, seconds: float, deadline: float) -> None:
        """Hold still for `seconds` [s], but not past the deadline."""
        seconds = min(seconds, deadline - self.time())
        if seconds > 0:
            self.robot.wait(seconds)
