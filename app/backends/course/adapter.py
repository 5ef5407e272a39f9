"""The real Franka through the course's ROS API (`core.interfaces.ArmController`).

`FrankaRobot` only talks to the objects it is given: on the lab, the stand-ins of the course
bridge's client (`app.backends.course.client`), whose calls run on the lab's Python beside ROS;
in franka-sim, the same over the course API emulation; in the contract test, a recording fake of
the course API. What it reads from them may come as plain lists (through the bridge's JSON):
every reading goes through np.asarray.

On hardware the safety gate (`app.match.safety.SafeRobot`) validates every trajectory before it gets
here. The course's `safe_set_joint_positions_velocities` silently ignores a command whose
distance from the measured state, by the Euclidean norm over the 7 joints, exceeds 0.25 rad or
2.0 rad/s: this adapter checks every sample against the same norms (with a margin,
STREAM_MARGIN) before sending it, and
watches the stream (`StreamWatch`): when the measured pose stays further than STALL_TOL +
STALL_LAG_S x speed from the sample due now while moving less than FOLLOW_FRACTION of the
commands' advance, for more than STALL_PERIODS control periods, or does not come within
END_TOL of a trajectory's end within END_SETTLE_S of its last sample (refused, stalled,
blocked, or stopped by a collision reflex), it holds the arm, calls the course's
`enable_robot()` (after a reflex the real arm ignores every command until then) and raises
`ReflexError`, a BackendError, which the state machine's Recover handles, instead of streaming
into a void. These tolerances are `StreamTolerances`, a constructor argument (the module
constants by default). Control periods keep their schedule: the adapter's own compute
time does not stretch them. `--backend franka-sim` plays this same adapter over an emulation of
the course API (`app.backends.course.emulation`).

The hand (`gripper`): the Franka Hand's grasp succeeds only when the fingers stop within
GRASP_EPSILON of the commanded width, and a failed grasp holds nothing with force; the course's
`exec_gripper_cmd` returns whether the action finished, not whether it grasped, and its force
reading is always 0. So a close (the skills command width 0) is a grasp at the block's width,
and the adapter judges the grasp from where the fingers stopped (`GraspRecord`); a miss leaves
the hand open, so that what it reports reads as not holding.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Callable

import numpy as np

from motion import kinematics, panda
from motion.trajectory import Trajectory
from settings.model import ArenaSettings

from states.robot import (ArmStopped, BackendError, CameraFrame, ExecResult, GripperState,
                          JointState)

STREAM_POSE_STEP = 0.25  # [rad] the course's threshold: norm over 7 joints of q_cmd - q
STREAM_VELOCITY_STEP = 2.0  # [rad/s] the course's threshold: norm over 7 joints of dq_cmd - dq
# The course checks a command against the joint state when it receives it, a little after ours:
# the arm moves meanwhile (more on a busy computer), so we keep this fraction of its norms.
STREAM_MARGIN = 0.8  # [1]
# The measured pose lags the sample due now (impedance control): in the course API emulation
# at most 0.0038 rad (norm), at the end of a fast move, where the commands barely change
# (benchmarks/franka_sim_lag.py; tests/test_franka_sim.py checks it stays under 0.75 of the
# tolerance below). A stream
# that is ignored leaves the arm on the last accepted command: it coasts on that command's
# velocity and falls behind the stream only slowly (in the emulation about |dq| t^2 / 0.28 s),
# so a tolerance of a few hundredths of a rad is reached only after 0.1 s on a 30 % velocity
# move. The tolerance is a small floor that grows with the commanded speed.
# These are the defaults of StreamTolerances (measured on the emulation's PyBullet motor, not
# on the real impedance law: see StreamTolerances for which ones are likely to trip there).
STALL_TOL = 0.006  # [rad] norm over 7 joints of (sample due now - measured pose), at rest
STALL_LAG_S = 0.004  # [s] plus this much of the last command's speed (norm over 7 joints)
STALL_LAG_S2 = 1e-4  # [s^2] plus this much of the commands' acceleration (norm): the lag of a
# followed stream is largest where it accelerates (0.0038 rad at 20 rad/s^2 in the emulation)
STALL_PERIODS = 2  # [control periods] tolerated beyond the tolerance before BackendError
FOLLOW_FRACTION = 0.85  # [1] an arm moving less than this fraction of the commands' advance
# over a control period is not following them (a late period leaves a lag, but the arm keeps
# moving with the stream meanwhile)
END_TOL = 0.01  # [rad] norm: after the last sample the arm must come this close to the end ...
# [s] ... within this long (the final command resent each period). Under the real Panda's
# impedance law (no feed-forward, the wrist's K = 50 N m/rad) the arm settles from a move's end
# in about 0.2 s (benchmarks/franka_sim_lag.py over the emulation of that law): twice that.
END_SETTLE_S = 0.4
# The course's interface falls back from the impedance controller to the position-trajectory
# controller after 0.2 s without commands, and switches back on the next command (source: the
# course's franka_ros_interface): a stream after a pause begins with a switch, whose first
# commands are not acted on. The adapter first holds the measured pose this long.
CONTROLLER_IDLE_S = 0.2  # [s] fact
SWITCH_PRIME_S = 0.06  # [s] estimate: three times the emulation's 0.02 s switch latency
HOLD_VELOCITY_STEP = STREAM_MARGIN * STREAM_VELOCITY_STEP  # [rad/s] cut per period when holding
HOLD_MAX_PERIODS = 10  # [control periods] at most, to bring the arm to rest (2.6 rad/s per joint
# on all 7 is a norm of 6.9 rad/s: 4 periods)
WAIT_RESOLUTION_S = 1e-6  # [s] a wait this close to its end is over (float round-off)

# The Franka Hand through the course's exec_gripper_cmd (its source and franka_ros_interface):
# width clamped to [0.0001, 0.2] m, force to [0.01, 50] N, and `if force:` - a force of 0 or
# None is a move, not a grasp. We keep to the hand's own travel, 0.08 m.
GRIPPER_MIN_WIDTH = 0.0001  # [m] the course's clamp
GRIPPER_FORCE_MIN = 0.01  # [N] the course's clamp (and a grasp needs a force > 0)
GRIPPER_FORCE_CAP = 50.0  # [N] the course's ROS interface clamps grasp force to this
# A grasp succeeds only when the fingers stop within this of the commanded width (the hand's
# epsilon, inner = outer, fixed through the course API); after a failed grasp the hand holds
# nothing with force.
GRASP_EPSILON = 0.005  # [m]
# Estimate: under a grasp force the fingertip pads give, so a gripped block reads up to this
# much narrower than it is. The grasp is commanded at the block's width less half of it, which
# centres the +/-GRASP_EPSILON window on the reading of a nominal block: a 50 mm block, read as
# 49-50 mm, stops inside the window [44.5, 54.5] mm with 4.5 mm left on either side for a block
# cut a few mm off (whose sign is unknown).
GRASP_PAD_SQUEEZE = 0.001  # [m]
GRIPPER_SETTLE_S = 1.0  # [s] longest wait for the fingers after a command that did not block
GRIPPER_STEADY_S = 0.05  # [s] after a blocking command: the width must hold still this long
GRIPPER_STEADY_TOL = 1e-4  # [m] width change that counts as still
DEFAULT_GRASP_WIDTH = ArenaSettings.model_fields["block_size"].default  # [m] settings.arena


class ReflexError(ArmStopped):
    """The arm stopped following the stream (a collision reflex, a refusal or a block): it was
    held and the course's enable_robot() called, which clears a reflex (after one the real arm
    ignores every command until then). A BackendError: the state machine's Recover runs."""


@dataclass(frozen=True)
class StreamTolerances:
    """How far the measured arm may be from the stream before it counts as not following.

    The defaults are the module constants, set on the course API emulation's PyBullet motor
    (velocity feed-forward, stiff). Under the real Panda's joint impedance law (soft wrist,
    K = 50 N m/rad, no feed-forward, torque rate capped at 1 N m/ms, a steady-state error on the
    wrist joints) the likeliest to trip are `end_tol` (a steady-state wrist error of a few
    hundredths of a rad under gravity exceeds 0.01 rad by the norm, every move) with
    `end_settle_s` (a soft wrist decays slowly), then `stall_lag_s` / `stall_lag_s2` with
    `stall_periods` (without feed-forward the lag grows with speed, and the torque rate cap
    delays the start of a move, where the arm moves less than `follow_fraction` of the
    commands for more than 2 periods). Set them once the emulation's lag is measured."""

    stall_tol: float = STALL_TOL  # [rad] norm over 7 joints, at rest
    stall_lag_s: float = STALL_LAG_S  # [s] times the last command's speed
    stall_lag_s2: float = STALL_LAG_S2  # [s^2] times the commands' acceleration
    stall_periods: int = STALL_PERIODS  # [control periods] tolerated beyond the tolerance
    follow_fraction: float = FOLLOW_FRACTION  # [1] of the commands' advance over a period
    end_tol: float = END_TOL  # [rad] norm: the end must be reached this close ...
    end_settle_s: float = END_SETTLE_S  # [s] ... within this long after the last sample

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "stall_periods":
                if not isinstance(value, int) or value < 0:
                    raise ValueError(f"stall_periods must be an int >= 0, got {value!r}")
            elif f.name == "follow_fraction":
                if not 0.0 < value <= 1.0:
                    raise ValueError(f"follow_fraction must be in (0, 1], got {value!r}")
            elif f.name in ("stall_lag_s", "stall_lag_s2"):
                if not value >= 0.0:
                    raise ValueError(f"{f.name} must be >= 0, got {value!r}")
            elif not value > 0.0:
                raise ValueError(f"{f.name} must be > 0, got {value!r}")


DEFAULT_TOLERANCES = StreamTolerances()


def stream_refusal(q_cmd, dq_cmd, q, dq, margin: float = STREAM_MARGIN) -> str | None:
    """Why the course's safe_set_joint_positions_velocities would or might ignore (q_cmd,
    dq_cmd) at the measured (q, dq): its norms over the 7 joints (not a per-joint maximum),
    times `margin`, since the course checks against a reading taken a little later; None if
    the command is clear of them."""
    step = float(np.linalg.norm(np.asarray(q_cmd, float) - np.asarray(q, float)))
    if step > margin * STREAM_POSE_STEP:
        return (f"{step:.3f} rad from the measured pose (norm over 7 joints; the course "
                f"ignores > {STREAM_POSE_STEP}, we keep under {margin * STREAM_POSE_STEP:.3g})")
    vstep = float(np.linalg.norm(np.asarray(dq_cmd, float) - np.asarray(dq, float)))
    if vstep > margin * STREAM_VELOCITY_STEP:
        return (f"{vstep:.3f} rad/s from the measured velocity (norm over 7 joints; the course "
                f"ignores > {STREAM_VELOCITY_STEP}, we keep under "
                f"{margin * STREAM_VELOCITY_STEP:.3g})")
    return None


class StreamWatch:
    """Tells a stream the arm follows from one it does not (refused, stalled or blocked).

    Each control period, the pose measured before the next sample is compared with that
    sample (due now): further than stall_tol + stall_lag_s x the last command's speed +
    stall_lag_s2 x the commands' acceleration (norms over 7 joints) while moving less than
    follow_fraction of the commands' advance over the period is one period behind; more than
    stall_periods in a row is a stall (`StreamTolerances`)."""

    def __init__(self, tolerances: StreamTolerances = DEFAULT_TOLERANCES):
        self.tol = tolerances
        self.q_sent: np.ndarray | None = None  # the last command
        self.dq_sent = np.zeros(7)  # [rad/s] its velocity
        self.t_sent = 0.0  # [s] when it was sent
        self.speed = 0.0  # [rad/s] its velocity's norm
        self.q_before: np.ndarray | None = None  # the pose measured when it was sent
        self.behind = 0  # [control periods] in a row

    def sent(self, q, dq, q_measured, t: float) -> None:
        self.q_sent = np.asarray(q, dtype=float)
        self.dq_sent = np.asarray(dq, dtype=float)
        self.t_sent = t
        self.speed = float(np.linalg.norm(self.dq_sent))
        self.q_before = np.asarray(q_measured, dtype=float)

    def check(self, q_now, q_next, dq_next, t: float) -> str | None:
        """Why the arm is taken to have stopped following (after the period that ends at
        backend time t with q_now measured and the sample (q_next, dq_next) due), or None."""
        if self.q_sent is None:
            return None
        tol = self.tol
        q_now = np.asarray(q_now, dtype=float)
        q_next = np.asarray(q_next, dtype=float)
        lag = float(np.linalg.norm(q_next - q_now))
        period = max(t - self.t_sent, WAIT_RESOLUTION_S)
        accel = float(np.linalg.norm(np.asarray(dq_next, float) - self.dq_sent)) / period
        allowed = tol.stall_tol + tol.stall_lag_s * self.speed + tol.stall_lag_s2 * accel
        moved = float(np.linalg.norm(q_now - self.q_before))
        advanced = float(np.linalg.norm(q_next - self.q_sent))
        stuck = lag > allowed and moved < tol.follow_fraction * advanced
        self.behind = self.behind + 1 if stuck else 0
        if self.behind <= tol.stall_periods:
            return None
        return (f"measured pose {lag:.4f} rad (norm over 7 joints) from the last command "
                f"(tolerance {allowed:.4f} at {self.speed:.2f} rad/s, {accel:.1f} rad/s^2), "
                f"moving {moved:.4f} rad while the command moved {advanced:.4f}, for "
                f"{self.behind} control periods (> {tol.stall_periods})")


@dataclass(frozen=True)
class GraspRecord:
    """One grasp as the adapter judged it (the hand's own verdict is not in the course API)."""

    commanded_width: float  # [m] what exec_gripper_cmd was given
    force: float  # [N] ditto
    stopped_width: float  # [m] where the fingers stopped
    held: bool  # stopped within GRASP_EPSILON of the commanded width
    t: float  # [s] backend time of the judgement


class FrankaRobot:
    """Robot protocol over the course's ArmController (+ an image source for the camera).

    arm: an ArmController (or anything with its methods; readings may be plain lists).
    clock: backend time [s] (rospy.get_time on hardware).
    sleep: sleeps that many seconds of backend time (rospy.sleep).
    image_source: returns (RGB image, K) of the newest wrist-camera frame, or None.
    T_ee_camera: camera pose in the TCP frame (the course's per-team calibration).
    control_hz: [Hz] the stream's rate.
    grasp_width: [m] the block's width, at which a close is commanded as a grasp (default
      settings.arena.block_size).
    tolerances: when the arm counts as not following the stream (StreamTolerances).
    """

    def __init__(
        self,
        arm: Any,
        clock: Callable[[], float],
        sleep: Callable[[float], None],
        image_source: Callable[[], tuple[np.ndarray, np.ndarray] | None] | None = None,
        T_ee_camera: np.ndarray = panda.T_EE_CAMERA,
        control_hz: float = 240.0,
        *,
        grasp_width: float = DEFAULT_GRASP_WIDTH,
        tolerances: StreamTolerances = DEFAULT_TOLERANCES,
        switch_prime_s: float = SWITCH_PRIME_S,
    ):
        if control_hz <= 0:
            raise ValueError(f"control_hz must be > 0 Hz, got {control_hz}")
        if not 2 * GRASP_EPSILON < grasp_width <= panda.GRIPPER_MAX_WIDTH:
            raise ValueError(f"grasp_width must be in ({2 * GRASP_EPSILON:g}, "
                             f"{panda.GRIPPER_MAX_WIDTH:g}] m (the hand's travel), got "
                             f"{grasp_width}")
        if not isinstance(tolerances, StreamTolerances):
            raise ValueError(f"tolerances must be a StreamTolerances, got {tolerances!r}")
        if not 0.0 <= switch_prime_s <= CONTROLLER_IDLE_S:
            raise ValueError(f"switch_prime_s must be in [0, {CONTROLLER_IDLE_S}] s, got "
                             f"{switch_prime_s!r}")
        self.switch_prime_s = float(switch_prime_s)
        self.arm = arm
        self._clock = clock
        self._sleep = sleep
        self._image_source = image_source
        self.T_ee_camera = np.asarray(T_ee_camera, dtype=float)
        self.dt = 1.0 / control_hz
        self.grasp_width = float(grasp_width)
        # [m] what a close onto a block is commanded at (GRASP_PAD_SQUEEZE), within the hand
        self.grasp_command = _clamp_width(grasp_width - GRASP_PAD_SQUEEZE / 2)
        self.tolerances = tolerances
        self.last_grasp: GraspRecord | None = None
        self.reflexes_cleared = 0  # [1] enable_robot() calls after the arm stopped following
        self.switches = 0  # [1] streams primed for the interface's controller switch
        self._last_command_t: float | None = None  # [s] backend time of the last command
        self._t0 = clock()

    def start(self) -> None:
        """The start signal: backend time 0 from now."""
        self._t0 = self._clock()
        self._last_command_t = None  # on the old clock: the next stream primes the switch

    def time(self) -> float:
        return float(self._clock()) - self._t0

    def joint_state(self) -> JointState:
        q, dq = self._measured()
        return JointState(q=q, dq=dq, t=self.time())

    def execute(
        self, trajectory: Trajectory, deadline: float | None = None, stop_on_contact: bool = False
    ) -> ExecResult:
        """Stream the trajectory at the control rate through the course's safe API.

        Every sample is checked against the course's refusal norms before it is sent; a sample
        the course would ignore holds the arm where it is and raises BackendError; a measured
        pose that stops following the commands (`StreamWatch`) raises ReflexError once the
        arm is held and enable_robot() called. Ends at the trajectory's end or at `deadline`
        (backend time). (`stop_on_contact` is not available on this backend: the course API
        reports no contacts.)"""
        q0, dq0 = self._measured()
        refusal = stream_refusal(*trajectory.at(0.0), q0, dq0)
        if refusal is not None:  # nothing sent: the arm is where it was
            raise BackendError(f"the course API may ignore the sample at trajectory start: "
                               f"{refusal}: replan from the current state")
        self._prime()
        start = self.time()
        watch = StreamWatch(self.tolerances)
        tick = start  # [s] the control periods' schedule: compute time does not stretch them
        while True:
            t = self.time()
            q_now, _ = self._measured()
            if deadline is not None and t >= deadline:
                q_end = self._hold()
                return ExecResult(False, "deadline", t, q_end)
            q, dq = trajectory.at(t - start)
            stalled = watch.check(q_now, q, dq, t)
            if stalled is not None:
                raise self._not_following(f"the arm stopped following the stream: {stalled}")
            q_chk, dq_chk = self._measured()  # fresh: the course checks the newest state
            refusal = stream_refusal(q, dq, q_chk, dq_chk)
            if refusal is not None:
                if watch.q_sent is not None:
                    self._hold()
                where = "trajectory start" if watch.q_sent is None else f"t={t - start:.3f} s"
                raise BackendError(f"the course API may ignore the sample at {where}: "
                                   f"{refusal}: replan from the current state")
            self._send(q, dq, t)
            watch.sent(q, dq, q_now, t)
            if t - start >= trajectory.duration:
                return self._arrive(trajectory.end, deadline)
            tick = max(tick + self.dt, self.time())  # late: the next period starts now
            self._wait_until(tick)

    def _prime(self) -> None:
        """After a pause (no command for CONTROLLER_IDLE_S: a gripper action, a computation)
        the course's interface is back on its position-trajectory controller and the next
        command only switches: hold the measured pose for SWITCH_PRIME_S first, so the stream
        starts on a running impedance controller."""
        now = self.time()
        if self.switch_prime_s <= 0.0 or (self._last_command_t is not None
                                          and now - self._last_command_t < CONTROLLER_IDLE_S):
            return
        end = now + self.switch_prime_s
        while self.time() < end - WAIT_RESOLUTION_S:
            q, _ = self._measured()
            self._send(q, np.zeros(7))
            self._wait_until(min(end, self.time() + self.dt))
        self.switches += 1

    def _send(self, q, dq, t: float | None = None) -> None:
        """One command to the course's impedance stream; `t` [s]: the backend time the caller
        already read this period (one clock read less per command over the bridge)."""
        self.arm.safe_set_joint_positions_velocities(q, dq)
        self._last_command_t = self.time() if t is None else t

    def _arrive(self, q_end: np.ndarray, deadline: float | None) -> ExecResult:
        """After the last sample: the arm must come within end_tol of the end within
        end_settle_s (the final command resent each period, which a refusal of the stream's
        last samples would otherwise leave unreached); ReflexError if it does not."""
        tol = self.tolerances
        q_end = np.asarray(q_end, dtype=float)
        settle_end = self.time() + tol.end_settle_s
        while True:
            q, dq = self._measured()
            gap = float(np.linalg.norm(q_end - q))
            t = self.time()
            if gap <= tol.end_tol:
                return ExecResult(True, "", t, q)
            if deadline is not None and t >= deadline:
                return ExecResult(False, "deadline", t, self._hold())
            if t >= settle_end - WAIT_RESOLUTION_S:
                raise self._not_following(
                    f"the arm did not reach the trajectory's end: {gap:.3f} rad (norm over 7 "
                    f"joints) from it {tol.end_settle_s:g} s after the last sample "
                    f"(> {tol.end_tol})")
            if stream_refusal(q_end, np.zeros(7), q, dq) is None:
                self._send(q_end, np.zeros(7), t)
            self._wait_until(min(settle_end, t + self.dt))

    def _not_following(self, what: str) -> BackendError:
        """The error for an arm that does not follow the stream, once it is held: after a
        collision reflex the real arm ignores every command until enable_robot(), so that is
        called (harmless when there was no reflex) and the arm held again at rest where it is
        (the re-enabled controller must not chase the last command before the reflex)."""
        self._hold()
        enable = getattr(self.arm, "enable_robot", None)
        if enable is None:
            return BackendError(f"{what}: refused, stalled or a collision reflex (this arm has "
                                f"no enable_robot() to clear one)")
        try:
            enable()
        except BackendError as exc:
            return BackendError(f"{what}: refused, stalled or a collision reflex; "
                                f"enable_robot() failed: {exc}")
        self.reflexes_cleared += 1
        self._hold()
        return ReflexError(f"{what}: refused, stalled or a collision reflex; the arm was held "
                           f"and enable_robot() called, which clears a reflex: replan from the "
                           f"current state")

    def _wait_until(self, t_end: float) -> None:
        left = t_end - self.time()
        if left > WAIT_RESOLUTION_S:
            self._sleep(left)

    def _measured(self) -> tuple[np.ndarray, np.ndarray]:
        q = self.arm.get_positions()
        dq = self.arm.get_velocities()
        if q is None or dq is None:
            raise BackendError("the arm reports no joint state (is franka_control running?)")
        q, dq = np.asarray(q, dtype=float).reshape(-1), np.asarray(dq, dtype=float).reshape(-1)
        if q.shape != (7,) or dq.shape != (7,):
            raise BackendError(f"the arm reports {q.size} joint positions and {dq.size} "
                               f"velocities, not 7")
        return q, dq

    def _hold(self) -> np.ndarray:
        """Bring the arm to rest where it is (the last command would otherwise keep pulling):
        the measured pose, its velocity cut by at most HOLD_VELOCITY_STEP per control period
        (the course ignores a bigger velocity step); returns the pose it was held at."""
        for _ in range(HOLD_MAX_PERIODS):
            q, dq = self._measured()
            speed = float(np.linalg.norm(dq))
            if speed <= HOLD_VELOCITY_STEP:
                self._send(q, np.zeros(7))
                return q
            self._send(q, dq * (1 - HOLD_VELOCITY_STEP / speed))
            self._sleep(self.dt)
        return q

    # -- the hand -----------------------------------------------------------------------------
    def gripper(self, width: float, force: float, deadline: float) -> GripperState:
        """Open (a move without force, to `width` within the hand's travel) or, when `width` is
        below the fingers' opening, grasp: at the block's width (`grasp_command`) when `width`
        is below it (the skills close to 0), at `width` otherwise, with `force` clamped to the
        course's [0.01, 50] N. Waits until the fingers hold still (up to GRIPPER_SETTLE_S,
        not past `deadline`).

        A grasp is judged from where the fingers stopped (the course's return value says only
        that the action finished, and its force reading is 0): within GRASP_EPSILON of the
        commanded width it held (`last_grasp`); anywhere else the hand holds nothing with
        force, whatever lies loose between the fingers, so it is opened fully (a move) and the
        state returned, the fingers' real readings, reads as not holding. Forces are reported
        as the hand reads them, never made up."""
        before = self.gripper_state()
        if width >= before.width:
            return self._gripper_action(_clamp_width(width), None, deadline)
        # onto a block: at its width; a close that starts narrower than that holds no block,
        # and is commanded as asked (closed fingers then read as empty to the skills)
        if width < self.grasp_command <= before.width:
            target = self.grasp_command
        else:
            target = _clamp_width(width)
        f = float(min(max(force, GRIPPER_FORCE_MIN), GRIPPER_FORCE_CAP))
        state = self._gripper_action(target, f, deadline)
        held = abs(state.width - target) <= GRASP_EPSILON
        self.last_grasp = GraspRecord(target, f, state.width, held, state.t)
        if held:
            return state
        return self._gripper_action(panda.GRIPPER_MAX_WIDTH, None, deadline)

    def _gripper_action(self, width: float, force: float | None, deadline: float) -> GripperState:
        """One exec_gripper_cmd (a move when force is None), then the wait for the fingers:
        the course's command blocks until the hand's action ends and returns a bool; one that
        returns None did not block, so it gets GRIPPER_SETTLE_S (never past `deadline`)."""
        if force is None:
            done = self.arm.exec_gripper_cmd(width)
        else:
            done = self.arm.exec_gripper_cmd(width, force)
        end = min(deadline, self.time() + GRIPPER_SETTLE_S)
        if done is None:
            while (left := end - self.time()) > WAIT_RESOLUTION_S:
                self._sleep(min(self.dt, left))
            return self.gripper_state()
        state = self.gripper_state()
        still_since = self.time()
        while self.time() < end and self.time() - still_since < GRIPPER_STEADY_S:
            self._sleep(self.dt)
            now = self.gripper_state()
            if abs(now.width - state.width) > GRIPPER_STEADY_TOL:
                still_since = self.time()
            state = now
        return state

    def gripper_state(self) -> GripperState:
        state = self.arm.get_gripper_state()
        if not state:
            raise BackendError("the Franka Hand reports no state (is the gripper connected?)")
        pos = np.asarray(state["position"], dtype=float).reshape(-1)
        force = np.asarray(state["force"], dtype=float).reshape(-1)
        if pos.shape != (2,) or force.shape != (2,):
            raise BackendError(f"the Franka Hand reports {pos.size} finger positions and "
                               f"{force.size} forces, not 2 each")
        return GripperState(positions=(float(pos[0]), float(pos[1])),
                            forces=(float(force[0]), float(force[1])), t=self.time())

    def camera(self) -> CameraFrame:
        if self._image_source is None:
            raise BackendError("no wrist-camera image source was given to the franka backend")
        got = self._image_source()
        if got is None:
            raise BackendError("the wrist camera has not published a frame yet")
        image, K = got
        q, _ = self._measured()
        T_base_camera = kinematics.forward(q) @ self.T_ee_camera
        return CameraFrame(image=np.asarray(image, dtype=np.uint8), K=np.asarray(K, float),
                           T_base_camera=T_base_camera, t=self.frame_time(),
                           dist=getattr(self._image_source, "dist", None))

    def frame_time(self) -> float:
        """[s] backend time of the newest image's capture: its header stamp (the course's clock,
        as the driver stamped it) where it has one and it is not in the future, else now. The
        pose paired with it is the one at the request: a look is taken with the arm still."""
        now = self.time()
        stamp = getattr(self._image_source, "stamp", None)
        if stamp is None:
            return now
        return min(float(stamp) - self._t0, now)

    def enable(self) -> bool:
        """The course's enable_robot() (error recovery after a reflex); the adapter already
        calls it itself when the arm stops following a stream."""
        enable = getattr(self.arm, "enable_robot", None)
        if enable is not None:
            enable()
        return True

    def wait(self, seconds: float) -> None:
        end = self.time() + seconds
        while (left := end - self.time()) > WAIT_RESOLUTION_S:
            self._sleep(min(self.dt, left))


def _clamp_width(width: float) -> float:
    """[m] a finger opening within the hand's travel (and the course's lower clamp)."""
    return float(min(max(width, GRIPPER_MIN_WIDTH), panda.GRIPPER_MAX_WIDTH))


# -- the team ------------------------------------------------------------------------------------

TEAMS = ("red", "blue")


def check_team(expected: str, param_value) -> None:
    """The course's ObjectDetector reads the ROS parameter `team` and picks the camera mount by
    it: a `--team` it does not match raises BackendError in one line naming both."""
    value = param_value.decode() if isinstance(param_value, bytes) else param_value
    if value == expected and expected in TEAMS:
        return
    if value in TEAMS:
        fix = f"set it to {expected!r} or run with --team {value}"
    else:
        fix = f"set it to {expected!r} (one of {', '.join(TEAMS)})"
    raise BackendError(f"team mismatch: --team {expected} but the ROS parameter team is "
                       f"{value!r} (the course's ObjectDetector picks the camera mount by it): "
                       f"{fix}")


# -- the wrist camera's ROS messages -------------------------------------------------------------

IMAGE_CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1}


def image_from_message(msg) -> np.ndarray:
    """(H, W, 3) uint8 RGB from a sensor_msgs/Image (encoding rgb8, bgr8 or mono8), honouring
    its row `step`; raises BackendError naming an unsupported encoding or a short buffer."""
    channels = IMAGE_CHANNELS.get(msg.encoding)
    if channels is None:
        raise BackendError(f"wrist camera encoding {msg.encoding!r} is not supported "
                           f"(expected one of {', '.join(IMAGE_CHANNELS)})")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    buf = np.frombuffer(msg.data, np.uint8)
    if step < w * channels or buf.size < h * step:
        raise BackendError(f"wrist camera image of {buf.size} bytes is short for {h} rows of "
                           f"step {step} ({w} x {channels} channels)")
    img = buf[: h * step].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    if msg.encoding == "bgr8":
        img = img[:, :, ::-1]
    elif channels == 1:
        img = np.repeat(img, 3, axis=2)
    return np.ascontiguousarray(img)


class ImageSource:
    """Newest wrist-camera frame (Image) and intrinsics (CameraInfo), without cv_bridge.

    `on_image` / `on_info` are the topic callbacks (rospy's on hardware, the course API
    emulation's in franka-sim); calling the source returns (RGB image, K) or None before both
    arrived. `poll`, when given, is called first (the emulation renders a frame on request)."""

    def __init__(self, poll: Callable[[], None] | None = None):
        self._poll = poll
        self._image: np.ndarray | None = None
        self.stamp: float | None = None  # [s] the newest image's header stamp, if it had one
        self._K: np.ndarray | None = None
        self.dist: np.ndarray | None = None  # (5,) the published lens distortion, or None
        self._error: str | None = None
        self.frames = 0  # [1] images received

    def on_image(self, msg) -> None:
        try:
            self._image = image_from_message(msg)
            # seconds: the bridge (bridge.message_stamp) and the emulation send plain numbers
            stamp = getattr(getattr(msg, "header", None), "stamp", None)
            self.stamp = None if stamp is None else float(stamp)
            self.frames += 1
            self._error = None
        except BackendError as exc:  # a callback must not raise; the next call reports it
            self._error = str(exc)

    def on_info(self, msg) -> None:
        self._K = np.array(msg.K, dtype=float).reshape(3, 3)
        D = np.asarray(getattr(msg, "D", ()) or (), dtype=float).ravel()
        # the lab's calibrated lens (plumb_bob); none, or all zeros, is a pinhole
        self.dist = D[:5] if D.size >= 4 and np.any(D) else None

    def __call__(self):
        if self._poll is not None:
            self._poll()
        if self._error is not None:
            raise BackendError(self._error)
        if self._image is None or self._K is None:
            return None
        return self._image, self._K


# -- start-up ------------------------------------------------------------------------------------

STARTUP_CHECKS = ("arm state", "gripper state", "camera frames", "camera mount")
STARTUP_POLL_S = 0.05  # [s] backend time between looks for the first camera frame


def startup_check(arm, detector, image_source, clock: Callable[[], float],
                  sleep: Callable[[float], None], timeout_s: float) -> np.ndarray:
    """Before the match: the arm state, the gripper state, camera frames and the camera mount,
    in this order (STARTUP_CHECKS). Raises BackendError naming the first one missing, in one
    line; returns the mount (4, 4) T_ee_camera. Frames are awaited up to timeout_s [s] of
    backend time (the only wait); readings may be plain lists."""
    if not timeout_s > 0:
        raise ValueError(f"timeout_s must be > 0 s, got {timeout_s}")

    def missing(what: str, why: str) -> BackendError:
        return BackendError(f"start-up check: no {what}: {why}")

    def ask(what: str, call: Callable):
        try:
            return call()
        except Exception as exc:  # noqa: BLE001 - any failure of the call means it is missing
            raise missing(what, f"{type(exc).__name__}: {exc}") from exc

    q, dq = ask("arm state", arm.get_positions), ask("arm state", arm.get_velocities)
    for name, v in (("get_positions()", q), ("get_velocities()", dq)):
        if _numbers(v, (7,)) is None:
            raise missing("arm state", f"ArmController.{name} gave {_short(v)}, not 7 numbers")
    g = ask("gripper state", arm.get_gripper_state)
    if (not isinstance(g, dict) or _numbers(g.get("position"), (2,)) is None
            or _numbers(g.get("force"), (2,)) is None):
        raise missing("gripper state", f"ArmController.get_gripper_state() gave {_short(g)}")
    end = float(clock()) + timeout_s
    while ask("camera frames", image_source) is None:
        if float(clock()) >= end:
            raise missing("camera frames", f"no wrist-camera image and camera info within "
                                           f"{timeout_s:g} s (check the image topic settings)")
        sleep(min(STARTUP_POLL_S, max(0.0, end - float(clock()))))
    H = ask("camera mount", detector.get_H_ee_camera)
    T = rigid_mount(H)
    if T is None:
        raise missing("camera mount", f"ObjectDetector.get_H_ee_camera() gave {_short(H)}, "
                                      f"not a rigid 4 x 4 transform")
    return T


def rigid_mount(H) -> np.ndarray | None:
    """The course's camera mount (get_H_ee_camera: 4 x 4, or 3 x 4) as a (4, 4) rigid
    transform, or None when it is not one."""
    T = _numbers(H, None)
    if T is not None and T.shape == (3, 4):
        T = np.vstack([T, [0.0, 0.0, 0.0, 1.0]])
    ok = (T is not None and T.shape == (4, 4)
          and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-3))
    return T if ok else None


def _numbers(value, shape: tuple[int, ...] | None) -> np.ndarray | None:
    """value as a finite float array (of `shape`, when given), or None if it is not one."""
    if value is None:
        return None
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None
    if (shape is not None and a.shape != shape) or not np.all(np.isfinite(a)):
        return None
    return a


def _short(value) -> str:
    return " ".join(repr(value).split())[:60]
