"""`SimRobot`: the `states.robot.Robot` protocol over a SimWorld's Panda.

Trajectories stream as position targets with velocity feed-forward at realistic torques, the
targets interpolated at every physics step; deadlines, contacts and the safety monitor are
checked at the control rate. Backend time starts at 0 at `start()` (or construction).

Compute-time charging (`sim.charge_compute`): the wall time the controller spends between
backend calls - from the return of one call to the entry of the next - is stepped as physics
before the next call is served, as the turntable keeps turning on hardware while you think.
Physics and rendering inside a call are not charged. `realism.compute_factor` multiplies the
charge (a slower computer).

Realism (`settings.realism`, drawn by `app.backends.sim.realism.RobotRealism`): the camera
renders from its true mount while frames carry the believed pose (the nominal mount plus
`offsets.camera_*`) at the measured joint angles; the joint encoders read the true angles plus
a constant offset, and commands are in the encoders' terms; finger readings carry noise;
frames may be dropped, late, blurred, noisy or show a spurious tag.

Every call runs as a generator that yields once per physics step it needs, driven by a clock
(`app.backends.sim.lockstep`): alone, each yield steps the world; head to head, the other
robot's calls advance in the same world steps, each robot on its own computer.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import inspect
import time as _time

import numpy as np
import pybullet as pb

from states.robot import (CameraFrame, CameraUnavailable, ExecResult, GripperState, JointState,
                          SafetyError)
from app.backends.sim import framing, imaging, layout
from app.backends.sim.camera import Renderer
from app.backends.sim.lockstep import SoloClock
from app.backends.sim.monitor import SafetyMonitor
from app.backends.sim.realism import RobotRealism
from app.backends.sim.world import ARM_FORCES, ARM_JOINTS, FINGER_JOINTS, HAND_LINK, SimWorld
from motion import kinematics, panda
from motion.trajectory import Limits, LimitViolation, Trajectory, validate
from settings.model import Settings

START_TOL = 0.05  # [rad] a trajectory must start this close to the measured configuration
GRIPPER_SETTLE_SPEED = 1e-3  # [m/s] finger speed under which the gripper has settled
GRIPPER_SETTLE_S = 0.05  # [s] the fingers must stay settled this long
GRIPPER_MIN_S = 0.05  # [s] before settling may be declared (the motor needs to start)
# [1] both finger motors at this share of the commanded force: blocked on an object, the grasp
# is made (the Franka's grasp ends there) even while the squeezed block still rocks them
GRIPPER_GRIP_FRACTION = 0.95
PANDA_LIMITS = Limits.scaled(1.0, 1.0, 1.0)  # the robot's own limits; settings only scale down
FLOW_STRIDE = 4  # [px] motion blur's flow is computed on this grid, then interpolated
MAX_CHARGE_S = 30.0  # [s] one charge is capped: a debugger pause must not end the match
FRAME_TIMEOUT_S = 0.1  # [s] a camera request with no frame coming gives up after this
STOPPED = "protective stop"  # ExecResult.reason while a protective stop holds the arm


def _backend_call(method):
    """Charge the controller's compute time before the call; restart the meter after it.

    The call (charge included) runs on the robot's clock: `method` is a generator yielding per
    physics step, or a plain method that needs none."""
    stepped = inspect.isgeneratorfunction(method)

    def call(self, args, kwargs):
        yield from self._charge()
        if stepped:
            return (yield from method(self, *args, **kwargs))
        return method(self, *args, **kwargs)

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return self.clock.drive(call(self, args, kwargs))
        finally:
            self._wall_mark = _time.perf_counter()

    return wrapper


def fingers_done(states, force: float) -> bool:
    """Whether a gripper command is done now, from the two fingers' PyBullet joint states
    (position, velocity, reactions, applied force): both still, or both pushing at the
    commanded force (blocked on a block). A turntable block squeezed while the disk turns under
    it rocks the fingers at a few mm/s for as long as it is held, tilting in the grasp: waiting
    for still fingers kept the hand down for up to 1.9 s (median 0.43 s). The two longest of 512
    such closes (in an ablation of blue seeds 4-7) were its two matches whose block hung tilted
    44 degrees in the hand at the tower and fell off at its release."""
    if max(abs(st[1]) for st in states) <= GRIPPER_SETTLE_SPEED:
        return True
    return force > 0 and min(abs(st[3]) for st in states) >= GRIPPER_GRIP_FRACTION * force


class SimRobot:
    """A team's Panda in `world`, implementing states.robot.Robot.

    `settings`: that robot's own settings (default: the world's, i.e. our team's); `clock`
    drives its calls (default: a SoloClock stepping the world, one robot alone)."""

    def __init__(self, world: SimWorld, settings: Settings | None = None, clock=None):
        s = world.settings if settings is None else settings
        self.world = world
        self.clock = SoloClock(world.step) if clock is None else clock
        self.p = world.p
        self.team = s.team
        self.body = world.robots[self.team]
        self.settings = s
        self.T_world_base = layout.T_world_base(world.arena, self.team)
        self.control_dt = 1.0 / s.robot.control_hz  # [s]
        self.substeps = max(1, int(round(s.sim.physics_hz / s.robot.control_hz)))
        self.monitor = SafetyMonitor(world, self.team, s.safety.floor_z, s.safety.joint_margin)
        scene = None if s.sim.frames == "full" or world.gui else framing.Scene(world, s.sim.frames)
        self.renderer = Renderer(world.p, s.sim.camera_width, s.sim.camera_height,
                                 s.sim.camera_hfov_deg, world.egl_plugin, scene)
        self.realism = RobotRealism.draw(s, self.team)
        # The believed mount (what frames are delivered with) and the true one (rendered from).
        self.T_ee_camera = panda.T_EE_CAMERA.copy()
        self.T_ee_camera[:3, 3] += (s.offsets.camera_x, s.offsets.camera_y, s.offsets.camera_z)
        self.T_ee_camera_true = self.realism.T_ee_camera_true
        # the lens distorts the render; frames carry the intrinsics the camera publishes
        self.lens = self.realism.lens(self.renderer.K, (s.sim.camera_width, s.sim.camera_height))
        self._last_frame: CameraFrame | None = None
        self.charge_compute = s.sim.charge_compute
        self.frame_stamp = s.sim.frame_stamp
        self.compute_factor = s.realism.compute_factor
        self.charged_s = 0.0  # [s] backend time charged for controller compute
        self._finger_force = s.robot.gripper_force
        self.faults = None  # app.backends.sim.faults.FaultInjector: our scheduled faults
        self.start()

    # -- clock and charging -----------------------------------------------------------------

    def start(self) -> None:
        """The start signal: backend time 0 now, compute charging from here."""
        self._t0_steps = self.world.steps
        self._wall_mark = _time.perf_counter()
        self._owed_s = 0.0  # [s] compute time not yet stepped (less than one physics step)

    @contextlib.contextmanager
    def uncharged(self):
        """Wall time spent inside is the application's own (display, referee), not the
        controller's: it is not charged to the match clock."""
        start = _time.perf_counter()
        try:
            yield
        finally:
            self._wall_mark += _time.perf_counter() - start

    def _charge(self):
        """Physics steps for the compute time since the last call (the arm holds meanwhile)."""
        stall = self.faults.compute_extra() if self.faults is not None else 0.0
        if not self.charge_compute and not stall:
            return
        spent = stall
        if self.charge_compute:
            spent += min(_time.perf_counter() - self._wall_mark, MAX_CHARGE_S) * self.compute_factor
        owed = self._owed_s + spent  # fractions of a step carry over: many short thinks add up
        n = int(owed / self.world.dt)
        self._owed_s = owed - n * self.world.dt
        if n > 0:
            self.charged_s += n * self.world.dt
            yield from self._step(n)

    def _now(self) -> float:
        return (self.world.steps - self._t0_steps) * self.world.dt

    def _step(self, n: int):
        """Physics steps, the monitor checked once per control period."""
        for _ in range(n):
            yield
            if (self.world.steps - self._t0_steps) % self.substeps == 0:
                self.monitor.check_state(self._now())

    @_backend_call
    def time(self) -> float:
        return self._now()

    # -- arm --------------------------------------------------------------------------------

    def _q_dq(self) -> tuple[np.ndarray, np.ndarray]:
        """The true joint angles and velocities (the world's)."""
        states = self.p.getJointStates(self.body, ARM_JOINTS)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def _measured(self) -> tuple[np.ndarray, np.ndarray]:
        """What the encoders read: the true angles plus their constant offsets."""
        q, dq = self._q_dq()
        return q + self.realism.joint_offsets, dq

    @_backend_call
    def joint_state(self) -> JointState:
        q, dq = self._measured()
        return JointState(q, dq, self._now())

    def _command(self, q: np.ndarray, dq: np.ndarray) -> None:
        self.p.setJointMotorControlArray(
            self.body, ARM_JOINTS, pb.POSITION_CONTROL, targetPositions=q.tolist(),
            targetVelocities=dq.tolist(), forces=ARM_FORCES.tolist(),
        )

    def _validate(self, traj: Trajectory) -> None:
        """The backend's own last check before streaming: the same validation as the safety
        gate (`motion.trajectory.validate`), at the Panda's full limits, and that the
        trajectory starts where the arm is. A configuration past the joint limits also counts
        as a breach in the monitor."""
        if not self.monitor.check_command(traj.q, self._now()):
            raise SafetyError(f"trajectory leaves the joint limits: {self.monitor.events[-1:]}")
        q_now, _ = self._measured()
        gap = np.abs(traj.q[0] - q_now).max()
        if gap > START_TOL:
            raise SafetyError(f"trajectory starts {gap:.3f} rad from the measured configuration "
                              f"(allowed {START_TOL})")
        floor = self.settings.safety.floor_z - self.T_world_base[2, 3]  # in the base frame
        try:
            validate(traj, PANDA_LIMITS, floor_z=floor)
        except LimitViolation as exc:
            raise SafetyError(f"trajectory refused by the simulator: {exc}") from exc

    @_backend_call
    def execute(self, trajectory: Trajectory, deadline: float | None = None,
                stop_on_contact: bool = False):
        self._validate(trajectory)
        offsets = self.realism.joint_offsets  # commands are in the encoders' terms
        dt = self.world.dt
        k = 0
        reason, contacts = "", ()
        faults = self.faults
        if faults is not None and faults.arm_stopped():  # nothing moves until re-enabled
            q_now, _ = self._q_dq()
            self._command(q_now, np.zeros(7))
            return ExecResult(ok=False, reason=STOPPED, t=self._now(), q=q_now + offsets)
        while True:
            tau = k * dt
            if tau > trajectory.duration + 1e-12:
                break
            now = self._now()
            if deadline is not None and now >= deadline:
                reason = "deadline"
                break
            q, dq = trajectory.at(tau)
            self._command(q - offsets, dq)
            yield
            k += 1
            if faults is not None:
                faults.on_motion(k * dt, self)
                if faults.arm_stopped():
                    reason = STOPPED
                    break
            if (self.world.steps - self._t0_steps) % self.substeps == 0:
                touched = self.monitor.check_state(self._now())
                if stop_on_contact and touched:
                    reason = "contact"
                    contacts = tuple(sorted({self.world.names.get(b, str(b)) for _, b in touched}))
                    break
        q_end, _ = self._q_dq()
        if reason:
            self._command(q_end, np.zeros(7))  # hold where it stopped
        else:
            self._command(trajectory.end - offsets, np.zeros(7))
        return ExecResult(ok=not reason, reason=reason, t=self._now(), q=q_end + offsets,
                          contacts=contacts)

    @_backend_call
    def enable(self) -> bool:
        """Re-enable the arm after a protective stop (as the Franka's error recovery); False
        while the stop's cause lasts. True, doing nothing, when the arm is not stopped."""
        return True if self.faults is None else self.faults.enable()

    @_backend_call
    def wait(self, seconds: float):
        yield from self._step(max(0, int(round(seconds / self.world.dt))))

    # -- gripper ----------------------------------------------------------------------------

    def _gripper_state(self) -> GripperState:
        states = self.p.getJointStates(self.body, FINGER_JOINTS)
        return GripperState(
            positions=self.realism.finger_reading((float(states[0][0]), float(states[1][0]))),
            forces=(abs(float(states[0][3])), abs(float(states[1][3]))),
            t=self._now(),
        )

    @_backend_call
    def gripper_state(self) -> GripperState:
        return self._gripper_state()

    @_backend_call
    def gripper(self, width: float, force: float, deadline: float):
        """Drive both fingers to width/2 with at most `force` [N] each, at robot.gripper_speed.

        Closing on a block wider than `width` stops at the block and squeezes it with `force`
        (as the Franka's grasp): command a width below the block's to grasp it. The command
        returns once the fingers are done (`fingers_done`) or at the deadline.
        """
        width = float(np.clip(width, 0.0, panda.GRIPPER_MAX_WIDTH))
        force = float(np.clip(force, 0.0, 70.0))
        speed = self.settings.robot.gripper_speed / 2  # [m/s] per finger
        self.world.forget_finger_contacts(self.body)  # PyBullet's stale contacts (world.py)
        if self.faults is not None and force > 0 and width < self.world.arena.block_size:
            self.faults.on_grasp()
        for j in FINGER_JOINTS:
            self.p.setJointMotorControl2(self.body, j, pb.POSITION_CONTROL,
                                         targetPosition=width / 2, force=force, maxVelocity=speed)
        t_start, settled_since = self._now(), None
        while self._now() < deadline:
            yield from self._step(self.substeps)
            states = self.p.getJointStates(self.body, FINGER_JOINTS)
            if not fingers_done(states, force) or self._now() - t_start < GRIPPER_MIN_S:
                settled_since = None
            elif settled_since is None:
                settled_since = self._now()
            elif self._now() - settled_since >= GRIPPER_SETTLE_S:
                break
        return self._gripper_state()

    def held_block(self) -> str | None:
        """The block both fingers touch now (truth, for faults), if any."""
        touching = [{cp[2] for cp in self.p.getContactPoints(bodyA=self.body, linkIndexA=link)}
                    for link in FINGER_JOINTS]
        both = touching[0] & touching[1]
        return next((b.name for b in self.world.blocks.values() if b.body in both), None)

    # -- camera -----------------------------------------------------------------------------

    def T_base_camera(self, q: np.ndarray | None = None) -> np.ndarray:
        """(4, 4) believed camera pose (OpenCV axes) in the base frame at q (default:
        measured): what a frame is delivered with."""
        if q is None:
            q, _ = self._measured()
        return kinematics.forward(q) @ self.T_ee_camera

    def T_world_camera_true(self) -> np.ndarray:
        """(4, 4) where the camera really is now (true joints, true mount), world frame."""
        q, _ = self._q_dq()
        return self.T_world_base @ kinematics.forward(q) @ self.T_ee_camera_true

    @_backend_call
    def camera(self):
        """A frame: rendered from the true camera, then the camera path's realism (a spurious
        tag, motion blur, noise); delivered `frame_latency_s` later, stamped with the capture
        time and the believed pose at capture (a camera driver stamps its images when they are
        taken). A dropped request returns the previous frame unchanged."""
        r = self.realism
        r.frames["requested"] += 1
        fault = self.faults.camera() if self.faults is not None else None
        if fault == "blackout" or (fault is not None and self._last_frame is None):
            yield from self._step(int(round(FRAME_TIMEOUT_S / self.world.dt)))
            raise CameraUnavailable(f"no camera frame within {FRAME_TIMEOUT_S} s")
        if fault == "freeze":  # a stuck driver: the last frame again, stamp and all
            return self._last_frame
        if fault == "restamp":  # ... or the old pixels under a new stamp and pose
            return dataclasses.replace(self._last_frame, T_base_camera=self.T_base_camera(),
                                       t=self._now())
        if self._last_frame is not None and r.drop_frame():
            r.frames["dropped"] += 1
            return self._last_frame
        t_capture, T_base_camera = self._now(), self.T_base_camera()
        image = self.image(self.T_world_camera_true())
        latency = r.settings.frame_latency_s
        if latency > 0:  # the frame arrives this much later, the world moving on meanwhile
            yield from self._step(int(round(latency / self.world.dt)))
        K, dist = self.lens.published()
        if self.frame_stamp == "delivery":
            t_capture, T_base_camera = self._now(), self.T_base_camera()
        frame = CameraFrame(image, K, T_base_camera, t_capture, dist)
        self._last_frame = frame
        return frame

    def image(self, T_world_camera: np.ndarray) -> np.ndarray:
        """The camera path's image from a world pose: the render, then (realism) a spurious tag,
        the motion blur, the lens distortion and the sensor noise. No time passes."""
        return camera_path(self, T_world_camera)

    def _flow(self, depth, seg, T_world_camera, exposure_s) -> np.ndarray:
        """[px] image motion of what each pixel sees during the exposure: blocks move with
        their velocities, the disk turns, our own hand moves with the camera, the rest stands.
        Computed on every FLOW_STRIDE-th pixel and interpolated (the flow is smooth)."""
        import cv2

        p = self.p
        full_h, full_w = depth.shape
        depth, seg = depth[::FLOW_STRIDE, ::FLOW_STRIDE], seg[::FLOW_STRIDE, ::FLOW_STRIDE]
        K = self.renderer.K.copy()
        K[:2] /= FLOW_STRIDE  # pixel (i, j) of the coarse grid is (S i, S j) of the image
        Pw = imaging.world_points(depth, K, T_world_camera)
        st = p.getLinkState(self.body, HAND_LINK, computeLinkVelocity=1)
        w_cam = np.array(st[7])
        c = T_world_camera[:3, 3]
        v_cam = np.array(st[6]) + np.cross(w_cam, c - np.array(st[0]))
        V = np.zeros_like(Pw)
        obj = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        bodies = {b.body for b in self.world.blocks.values()}
        for uid in np.unique(obj):
            mask = obj == uid
            if uid == self.world.turntable:
                w = p.getJointState(self.world.turntable, 0)[1]  # about world z at the origin
                V[mask] = w * np.stack([-Pw[mask][:, 1], Pw[mask][:, 0],
                                        np.zeros(int(mask.sum()))], axis=-1)
            elif uid in bodies:
                (v, wb), com = p.getBaseVelocity(int(uid)), p.getBasePositionAndOrientation(
                    int(uid))[0]
                V[mask] = np.array(v) + np.cross(np.array(wb), Pw[mask] - np.array(com))
            elif uid == self.body:
                V[mask] = v_cam + np.cross(w_cam, Pw[mask] - c)
        coarse = imaging.flow_field(depth, K, T_world_camera, V, (v_cam, w_cam), exposure_s)
        coarse = (coarse * FLOW_STRIDE).astype(np.float32)
        return cv2.resize(coarse, (full_w, full_h), interpolation=cv2.INTER_LINEAR)

    def safety_report(self) -> dict:
        return self.monitor.report()


def camera_path(robot, T_world_camera: np.ndarray) -> np.ndarray:
    """A simulated robot's camera image from a world pose (any engine's: `robot` has a
    `renderer` with render / render_layers, `realism`, `lens` and `_flow(depth, ids, T,
    exposure_s)`): the render, then (realism) a spurious tag, the motion blur, the lens
    distortion and the sensor noise."""
    r = robot.realism
    if not r.camera_effects:
        return robot.renderer.render(T_world_camera)
    s = r.settings
    if s.motion_blur:
        image, depth, ids = robot.renderer.render_layers(T_world_camera)
    else:
        image = robot.renderer.render(T_world_camera)
    if s.false_tag_rate > 0 and r.false_tags.random() < s.false_tag_rate:
        image, _ = imaging.paste_false_tag(image, r.false_tags)
        r.frames["false_tags"] += 1
    if s.motion_blur and s.exposure_s > 0:
        image = imaging.blur(image, robot._flow(depth, ids, T_world_camera, s.exposure_s))
    image = robot.lens.distort(image)
    return imaging.add_noise(image, s.image_noise_sigma, r.noise)
