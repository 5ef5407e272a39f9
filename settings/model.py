"""The settings model: every tunable of a match, grouped, with units and ranges.

Lengths are metres, angles radians, time seconds, unless a name says otherwise.
Arena positions are given for the blue team in its robot-local (base) frame; the red team's
are the mirror image (y negated), see `ArenaSettings.mirror_y`.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from settings import faults as _faults
from settings.realism import RealismSettings, apply_profile


class _Group(BaseModel):
    """A settings group: unknown keys are errors, assignments are validated."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


# [m] a position on the table in robot-local coordinates; the arena fits in +/-1.5 m.
Coordinate = Annotated[float, Field(ge=-1.5, le=1.5)]
XY = tuple[Coordinate, Coordinate]


class MatchSettings(_Group):
    duration_s: float = Field(240.0, gt=0, le=3600, description="[s] match length in backend time")


class ArenaSettings(_Group):
    base_world_y: float = Field(
        0.99, gt=0, le=3,
        description="[m] |y| of each robot base in the world frame (blue +, red -)"
    )
    platform_size: float = Field(0.25, gt=0, le=1, description="[m] side of the square platforms")
    platform_height: float = Field(0.20, gt=0, le=1, description="[m] top surface z of platforms")
    static_platform_xy: XY = Field(
        (0.562, 0.169), description="[m] static platform centre, blue robot-local (x, y)"
    )
    goal_platform_xy: XY = Field(
        (0.562, -0.169), description="[m] goal platform centre, blue robot-local (x, y)"
    )
    turntable_radius: float = Field(0.3048, gt=0, le=1, description="[m] turntable radius")
    turntable_height: float = Field(0.20, gt=0, le=1, description="[m] turntable top surface z")
    turntable_speed: float = Field(
        0.0523, ge=-1, le=1, description="[rad/s] turntable angular velocity about +z"
    )
    block_size: float = Field(0.05, gt=0.01, le=0.1, description="[m] cube side")
    block_mass: float = Field(0.1, gt=0, le=2, description="[kg] cube mass")
    static_grid_half: float = Field(
        0.0635, ge=0, le=0.1, description="[m] half spacing of the 2 x 2 static block grid"
    )
    static_noise: float = Field(
        0.0125, ge=0, le=0.03, description="[m] uniform xy noise of static blocks (+/-)"
    )
    dynamic_count: int = Field(
        8, ge=0, le=8, description="[blocks] dynamic blocks on the turntable"
    )
    dynamic_radius: float = Field(
        0.2413, gt=0, le=0.3, description="[m] nominal radius of dynamic blocks"
    )
    dynamic_radius_noise: float = Field(
        0.0127, ge=0, le=0.03, description="[m] uniform radius noise of dynamic blocks (+/-)"
    )
    dynamic_angle_noise: float = Field(
        0.1, ge=0, le=0.39, description="[rad] uniform angle noise of dynamic blocks (+/-)"
    )
    tag_size: float = Field(
        0.03773, gt=0, le=0.05, description="[m] side of a tag's black square"
    )

    def mirror_y(self, team: str) -> float:
        """+1 for blue, -1 for red: multiply blue robot-local y by this."""
        return 1.0 if team == "blue" else -1.0


class RobotSettings(_Group):
    velocity_scale: float = Field(
        1.0, gt=0, le=1, description="[1] fraction of the Panda's joint velocity limits used"
    )
    acceleration_scale: float = Field(
        0.5, gt=0, le=1, description="[1] fraction of the Panda's joint acceleration limits used"
    )
    jerk_scale: float = Field(
        0.1, gt=0, le=1, description="[1] fraction of the Panda's joint jerk limits used"
    )
    control_hz: float = Field(
        240.0, ge=50, le=1000, description="[Hz] rate at which trajectories are streamed"
    )
    gripper_force: float = Field(
        20.0, gt=0, le=70, description="[N] grasp force (the course's ROS interface clamps to 50)"
    )
    gripper_speed: float = Field(
        0.1, gt=0, le=0.2, description="[m/s] finger opening speed"
    )


class OffsetSettings(_Group):
    pregrasp_height: float = Field(
        0.05, ge=0.01, le=0.3, description="[m] TCP height above the grasp point before descending"
    )
    grasp_depth: float = Field(
        0.0, ge=-0.02, le=0.02, description="[m] TCP below the block centre at grasp (+ is deeper)"
    )
    retract_height: float = Field(
        0.10, ge=0.01, le=0.3, description="[m] straight lift after a grasp"
    )
    place_clearance: float = Field(
        0.004, ge=0, le=0.03, description="[m] gap left under a block before release"
    )
    preplace_height: float = Field(
        0.10, ge=0.01, le=0.3, description="[m] TCP height above the place pose before lowering"
    )
    camera_x: float = Field(0.0, ge=-0.05, le=0.05, description="[m] camera offset, TCP x")
    camera_y: float = Field(0.0, ge=-0.05, le=0.05, description="[m] camera offset, TCP y")
    camera_z: float = Field(0.0, ge=-0.05, le=0.05, description="[m] camera offset, TCP z")


class ToleranceSettings(_Group):
    ik_position: float = Field(
        1e-4, gt=0, le=0.01, description="[m] IK position tolerance"
    )
    ik_rotation: float = Field(
        1e-3, gt=0, le=0.1, description="[rad] IK rotation tolerance"
    )
    grasp_width_min: float = Field(
        0.040, ge=0, le=0.08, description="[m] finger opening below which a grasp is empty"
    )
    grasp_width_max: float = Field(
        0.058, ge=0, le=0.08, description="[m] finger opening above which nothing was gripped"
    )
    line_deviation: float = Field(
        0.001, gt=0, le=0.01, description="[m] allowed TCP deviation from a Cartesian line"
    )

    @model_validator(mode="after")
    def _widths_ordered(self) -> "ToleranceSettings":
        if self.grasp_width_min >= self.grasp_width_max:
            raise ValueError(
                f"grasp_width_min ({self.grasp_width_min}) must be below grasp_width_max "
                f"({self.grasp_width_max})"
            )
        return self


class StrategySettings(_Group):
    name: Literal["seed", "tower", "tower-classic"] = Field(
        "tower", description="strategy that makes the choices (states/strategies registry)"
    )
    static_only: bool = Field(False, description="skip the turntable")
    max_grasp_attempts: int = Field(
        3, ge=1, le=10, description="[attempts] per block before it is skipped"
    )
    dynamic_attempts: int = Field(
        4, ge=1, le=20, description="[attempts] dynamic grasps before resetting"
    )
    dynamic_roll_deg: float = Field(
        25.0, ge=0, le=60, description="[deg] gripper roll when grasping from the turntable"
    )
    params: dict[str, Any] = Field(
        default_factory=dict, description="free parameters of the chosen strategy"
    )


# The other team's Panda: a strategy name plays head to head; "still" stands at its neutral
# pose; "absent" leaves it out of the arena.
OPPONENT_MODES = ("still", "absent")
OpponentName = Literal[(*OPPONENT_MODES,
                        *get_args(StrategySettings.model_fields["name"].annotation))]


class OpponentSettings(_Group):
    strategy: OpponentName = Field(
        "still", description="the other team's Panda: a strategy it plays (head to head), "
                             "'still' (stands at its neutral pose) or 'absent' (not in the arena)"
    )
    config: str | None = Field(
        None, description="TOML file of the opponent's own settings (--opponent-config)"
    )
    overrides: list[str] = Field(
        default_factory=list,
        description="the opponent's own dotted.key=value settings (--opponent-set, repeatable)",
    )

    @property
    def plays(self) -> bool:
        """Whether the other team's Panda plays a strategy (head to head)."""
        return self.strategy not in OPPONENT_MODES


class SimSettings(_Group):
    gui: bool = Field(False, description="open a PyBullet window and pace at real time")
    physics_hz: float = Field(240.0, ge=120, le=2000, description="[Hz] physics step rate")
    solver_iterations: int = Field(
        150, ge=10, le=1000, description="[iterations] constraint solver iterations per step"
    )
    solver_residual: float = Field(
        1e-7, gt=0, le=1e-3, description="[(N s)^2] the constraint solver stops iterating "
        "before solver_iterations once one iteration changes the impulses by less than this "
        "(sum of squares); 1e-7 is PyBullet's own default"
    )
    sleep_after_s: float = Field(
        0.25, ge=0, le=10, description="[s] blocks settled this long, in contact only with "
        "settled blocks and static bodies, are put to sleep (app.backends.sim.sleep); 0: only "
        "Bullet's own 2 s timer; a contact from a moving body wakes them, as Bullet does"
    )
    charge_compute: bool = Field(
        True, description="controller compute time advances the match clock (as on hardware)"
    )
    frame_stamp: Literal["capture", "delivery"] = Field(
        "capture", description="a camera frame's time and camera pose: at its capture (as a "
        "camera driver stamps its images), or at its delivery realism.frame_latency_s later "
        "(a pipeline that stamps frames on arrival)"
    )
    camera_width: int = Field(800, ge=64, le=1920, description="[px] wrist camera image width")
    camera_height: int = Field(448, ge=48, le=1080, description="[px] wrist camera image height")
    camera_hfov_deg: float = Field(
        78.0, gt=10, lt=170, description="[deg] wrist camera horizontal field of view"
    )
    renderer: Literal["auto", "tiny", "egl"] = Field(
        "tiny", description="PyBullet renderer: TinyRenderer, EGL, or EGL with a fallback"
    )
    frames: Literal["full", "culled", "regions"] = Field(
        "regions", description="how TinyRenderer draws a frame at the full resolution: whole; "
        "robot links outside the view hidden (the same image); or also only the block regions "
        "at full resolution, the rest from a 4x smaller frame (the same tags); no effect with "
        "EGL or a GUI"
    )


MountShift = Annotated[float, Field(ge=-0.1, le=0.1)]  # [m] per TCP axis
MountTurn = Annotated[float, Field(ge=-15.0, le=15.0)]  # [deg] per TCP axis


VIEW_DISTANCE_MIN = 0.15  # [m] closer, the platform's blocks do not fit in the wrist frame


class CalibrationSettings(_Group):
    """The wrist camera's mount as the controller knows it, and its self-calibration."""

    online: bool = Field(
        True, description="estimate the camera mount from views of the static blocks at the "
        "start of the match (hand-eye self-calibration) and use it for all later perception",
    )
    translation: tuple[MountShift, MountShift, MountShift] = Field(
        (0.0, 0.0, 0.0), description="[m] TCP x, y, z: the mount's position minus the nominal "
        "one plus offsets.camera_* (written by `python -m app calibrate`)",
    )
    rotation_deg: tuple[MountTurn, MountTurn, MountTurn] = Field(
        (0.0, 0.0, 0.0), description="[deg] about TCP x, y, z: the mount's rotation relative "
        "to the nominal one (written by `python -m app calibrate`)",
    )
    height_sigma: float = Field(
        0.003, gt=0, le=0.05, description="[m] 1-sigma of a static block's resting height "
        "(the platform's top) in the calibration",
    )
    joint_sigma: float = Field(
        0.002, ge=0, le=0.02, description="[rad] 1-sigma of an encoder offset of joints 2-6, "
        "fitted with the mount (each view's kinematic error then does not land on the mount); "
        "0 takes the measured joints as exact",
    )
    focal_correction: float = Field(
        0.0, ge=-0.05, le=0.05, description="[1] the camera's focal lengths over the ones it "
        "publishes, minus 1 (written by `python -m app calibrate`)",
    )
    focal_sigma: float = Field(
        0.03, ge=0, le=0.1, description="[1] 1-sigma of the published focal length's error, "
        "fitted with the mount (from views at two distances); 0 takes the published intrinsics "
        "as exact",
    )
    view_distance: float = Field(
        0.32, ge=VIEW_DISTANCE_MIN, le=0.6, description="[m] camera to the static platform's "
        "centre"
    )
    far_view_distance: float = Field(
        0.42, ge=0, le=0.6, description="[m] camera to the platform's centre in every other wrist "
        "yaw's views, the first one's included (the focal length is observable only from two "
        "distances; at 0.45 m a third of them are out of reach); 0: all views at view_distance",
    )
    yaw_step_deg: float = Field(
        60.0, ge=10, le=180, description="[deg] between the wrist yaws of the views"
    )
    tilt_deg: float = Field(
        20.0, ge=0, le=35, description="[deg] wrist tilt off the vertical of the tilted views"
    )
    budget_s: float = Field(
        30.0, gt=0, le=120, description="[s] match time the calibration may take at most"
    )
    turntable_first_yaw_step_deg: float = Field(
        180.0, ge=10, le=360, description="[deg] when the strategy plays the turntable first "
        "(head to head): the calibration's views are only those of wrist yaws this far apart "
        "(fewer views, less turntable time)",
    )

    @field_validator("far_view_distance")
    @classmethod
    def _far_view_distance(cls, v: float) -> float:
        if 0 < v < VIEW_DISTANCE_MIN:
            raise ValueError(f"must be 0 (every view at view_distance) or in "
                             f"[{VIEW_DISTANCE_MIN}, 0.6] m")
        return v


class SafetySettings(_Group):
    floor_z: float = Field(
        0.195, ge=0, le=0.5, description="[m] no robot point (but links 0-3) below this z"
    )
    joint_margin: float = Field(
        0.0, ge=0, le=0.2, description="[rad] kept clear of every joint limit"
    )


class PerceptionSettings(_Group):
    source: Literal["own", "course"] = Field(
        "own",
        description="block detections: own = our OpenCV AprilTag pipeline on the wrist images; "
                    "course = the course's ObjectDetector.get_detections() (camera frame), "
                    "through the same fusion and belief",
    )
    detector: Literal["opencv", "apriltag"] = Field(
        "opencv",
        description="our pipeline's tag corner detector: opencv = cv2.aruco's ArucoDetector; "
                    "apriltag = the reference AprilTag 3 (the optional extra: pip install "
                    "'panda-stacker[apriltag]'); both feed the same pose solver and fusion",
    )
    corner_refine: Literal["edge", "contour", "subpix", "none", "apriltag"] = Field(
        "edge",
        description="the opencv detector's corner refinement: edge = each side fitted to the "
                    "image's edge (no corner bias); contour = OpenCV's CORNER_REFINE_CONTOUR "
                    "(the behaviour before: corners about 0.65 px inside, distances about 2% "
                    "long); subpix, none, apriltag = OpenCV's other methods",
    )
    apriltag_decimate: float = Field(
        1.0, ge=1.0, le=8.0,
        description="[1] detector apriltag: quads are searched on an image this many times "
                    "smaller (corners still refined at full resolution): faster, fewer small tags",
    )
    apriltag_threads: int = Field(
        1, ge=1, le=16, description="[1] detector apriltag: worker threads per frame"
    )
    undistort: bool = Field(
        True, description="undistort the tag corners with the distortion the camera publishes "
                          "with each frame (false: every frame taken as a pinhole)"
    )

    @model_validator(mode="after")
    def _apriltag_installed(self) -> "PerceptionSettings":
        if self.detector == "apriltag":
            from importlib import metadata

            try:
                metadata.distribution("apriltag-python")
            except metadata.PackageNotFoundError:
                raise ValueError("detector 'apriltag' needs the AprilTag 3 binding "
                                 "(apriltag-python), not installed: pip install "
                                 "'panda-stacker[apriltag]' (or: pip install apriltag-python)"
                                 ) from None
        return self


class FrankaSettings(_Group):
    """The lab's Panda through the course's ROS API (franka and franka-sim backends)."""

    image_topic: str = Field(
        "/camera/image_raw", min_length=1,
        description="wrist camera sensor_msgs/Image topic (the lab's camera driver publishes here)"
    )
    camera_info_topic: str = Field(
        "/camera/camera_info", min_length=1,
        description="wrist camera sensor_msgs/CameraInfo topic"
    )
    startup_timeout_s: float = Field(
        5.0, gt=0, le=60, description="[s] start-up check: wait this long for camera frames"
    )
    bridge_host: str = Field(
        "127.0.0.1", min_length=1,
        description="franka: where the course bridge listens "
                    "(python3 -m app.backends.course.bridge)"
    )
    bridge_port: int = Field(
        5200, ge=1, le=65535, description="[1] franka: the course bridge's TCP port"
    )
    bridge_timeout_s: float = Field(
        20.0, gt=0, le=600,
        description="[s] wall time a bridge call may take before the bridge counts as dead "
                    "(the longest call, a gripper action, takes up to 15 s)"
    )
    emulated_encoding: Literal["rgb8", "bgr8", "mono8"] = Field(
        "bgr8", description="franka-sim only: the emulated camera's image encoding"
    )
    emulation: CourseEmulationSettings = Field(
        default_factory=lambda: CourseEmulationSettings(),
        description="franka-sim only: the course API emulation's behaviours (facts of the "
                    "course's source and franka_ros_interface, or stated estimates)",
    )


# Per-joint values, joints 1-7.
Stiffness = Annotated[float, Field(ge=0.0, le=5000.0)]  # [Nm/rad]
Damping = Annotated[float, Field(ge=0.0, le=500.0)]  # [Nm s/rad]
JointTorque = Annotated[float, Field(ge=0.0, le=100.0)]  # [Nm]
Threshold = Annotated[float, Field(gt=0.0, le=1e4)]  # [Nm] or [N]: a high one never trips


class CourseEmulationSettings(_Group):
    """franka-sim only: what the course API EMULATION does, behaviour by behaviour. Each default
    is the lab's (a fact of the course's core/interfaces.py, core/safety.py, its vision
    pipeline getBlockPose.py, or franka_ros_interface's config and controllers, as named), or
    an estimate that says so. The emulation's truth: never read by the adapter."""

    # -- arm control (franka_ros_interface: motion_controller_interface.cpp and the
    #    effort_joint_impedance_controller)
    control: Literal["impedance", "position-motor"] = Field(
        "position-motor",
        description="streamed commands drive: impedance = the course's joint impedance law "
                    "(tau = coriolis + K e + D de, gravity compensated by the robot, no "
                    "feed-forward, torque rate capped; the faithful one); position-motor = "
                    "PyBullet's position motor with softened gains, the default until the "
                    "adapter copes with the impedance's lag (its trajectory-end check of 0.01 "
                    "rad within 0.05 s fails on the soft wrist's 0.2 s settling)",
    )
    impedance_stiffness: tuple[Stiffness, Stiffness, Stiffness, Stiffness, Stiffness, Stiffness,
                               Stiffness] = Field(
        (1200.0, 1000.0, 1000.0, 800.0, 300.0, 200.0, 50.0),
        description="[Nm/rad] K per joint (fact: franka_ros_controllers ros_controllers.yaml "
                    "effort_joint_impedance_controller k_gains)",
    )
    impedance_damping: tuple[Damping, Damping, Damping, Damping, Damping, Damping,
                             Damping] = Field(
        (50.0, 50.0, 50.0, 20.0, 20.0, 20.0, 10.0),
        description="[Nm s/rad] D per joint (fact: the same file's d_gains)",
    )
    torque_rate_limit: float = Field(
        1000.0, gt=0, le=1e6,
        description="[Nm/s] change of the impedance law's torque per joint (fact: the "
                    "controller's kDeltaTauMax, 1 Nm per 1 kHz cycle)",
    )
    friction_coulomb: tuple[JointTorque, JointTorque, JointTorque, JointTorque, JointTorque,
                            JointTorque, JointTorque] = Field(
        (0.2, 0.2, 0.2, 0.2, 0.1, 0.1, 0.1),
        description="[Nm] joint Coulomb friction (stiction alike) under impedance control "
                    "(estimate: small, the Franka's link-side torque loop hides most gear "
                    "friction); against the soft wrist K it leaves a steady-state error",
    )
    friction_viscous: tuple[Damping, Damping, Damping, Damping, Damping, Damping,
                            Damping] = Field(
        (0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05),
        description="[Nm s/rad] joint viscous friction under impedance control (estimate)",
    )
    command_timeout_s: float = Field(
        0.2, ge=0, le=1,
        description="[s] without a streamed command this long the interface falls back to the "
                    "position-trajectory controller, holding (fact: franka_ros_interface "
                    "robot_config.yaml controllers_config/command_timeout)",
    )
    switch_latency_s: float = Field(
        0.02, ge=0, le=1,
        description="[s] the first streamed command after a fallback starts the switch to the "
                    "impedance controller; it and every command for this long are not acted on, "
                    "the arm holding; the controller then starts at the measured pose "
                    "(estimate: one libfranka control-loop restart)",
    )
    # -- refusals (core/interfaces.py, core/safety.py, the impedance controller)
    pose_step_norm: float = Field(
        0.25, gt=0, le=10,
        description="[rad] safe_set_joint_positions_velocities ignores a command this far from "
                    "the measured pose, norm over 7 joints (fact: core/interfaces.py)",
    )
    velocity_step_norm: float = Field(
        2.0, gt=0, le=50,
        description="[rad/s] ... or this far from the measured velocity (fact: the same)",
    )
    table_z: float = Field(
        0.05, ge=-1, le=1,
        description="[m] the course's table check refuses a configuration whose end-effector "
                    "or joints 4-7 are below this z in the base frame, with its own FK (fact: "
                    "core/safety.py)",
    )
    controller_limit_check: bool = Field(
        True,
        description="the impedance controller's own silent refusal of a command outside the "
                    "joint limits or over a joint's velocity limit: it holds the last measured "
                    "pose (fact: EffortJointImpedanceController::jointCmdCallback)",
    )
    move_speed_ratio: float = Field(
        0.15, gt=0, le=1,
        description="[1] safe_move_to_position: the trajectory's duration is the slowest "
                    "joint's at this fraction of its velocity limit, at least 0.5 s / ratio "
                    "(fact: franka_interface ArmInterface._speed_ratio, move_to_joint_positions)",
    )
    # -- collision reflex (franka_ros_interface robot_config.yaml collision_config)
    reflex_joint_torque: tuple[Threshold, Threshold, Threshold, Threshold, Threshold, Threshold,
                               Threshold] = Field(
        (20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0),
        description="[Nm] an external torque over this on a joint trips the collision reflex "
                    "(fact: upper_torque_thresholds_nominal); the emulation estimates it from "
                    "the contact forces on the arm through the Jacobians",
    )
    reflex_cartesian_force: tuple[Threshold, Threshold, Threshold, Threshold, Threshold,
                                  Threshold] = Field(
        (20.0, 20.0, 20.0, 25.0, 25.0, 25.0),
        description="[N, N, N, Nm, Nm, Nm] ... or an external wrench at the TCP over this "
                    "(fact: upper_force_thresholds_nominal)",
    )
    reflex_filter_s: float = Field(
        0.01, ge=0, le=1,
        description="[s] time constant of the low-pass on the external torque estimate "
                    "(estimate: the robot's estimate is filtered; a one-step contact spike "
                    "should not trip it)",
    )
    # -- the Franka Hand (franka_interface gripper.py GripperInterface)
    hand_speed: float = Field(
        0.05, gt=0, le=0.2,
        description="[m/s] finger width speed of moves and grasps until set_gripper_speed "
                    "(fact: GripperInterface._gripper_speed)",
    )
    hand_width_range: tuple[Annotated[float, Field(ge=0.0, le=0.3)],
                            Annotated[float, Field(ge=0.0, le=0.3)]] = Field(
        (0.0001, 0.2),
        description="[m] exec_gripper_cmd clamps the width to this (fact: MIN_WIDTH, MAX_WIDTH)",
    )
    hand_force_range: tuple[Annotated[float, Field(ge=0.0, le=200.0)],
                            Annotated[float, Field(ge=0.0, le=200.0)]] = Field(
        (0.01, 50.0),
        description="[N] ... and the grasp force to this (fact: MIN_FORCE, MAX_FORCE)",
    )
    grasp_epsilon: float = Field(
        0.005, ge=0, le=0.1,
        description="[m] a grasp succeeds when the fingers stop within this of the commanded "
                    "width; a failed grasp stops squeezing (fact: grasp's epsilon_inner/outer)",
    )
    failed_grasp_force: float = Field(
        0.5, ge=0, le=70,
        description="[N] after a failed grasp the fingers hold where they stopped with at most "
                    "this force, no grasp force: a 0.1 kg block between them slips out on a "
                    "lift (estimate; 1 N would still carry it, 0 lets the fingers drift open)",
    )
    gripper_timeout_s: float = Field(
        15.0, gt=0, le=60,
        description="[s] exec_gripper_cmd waits this long and returns whether the action "
                    "finished, not whether it grasped (fact: wait_for_result(15))",
    )
    finger_force_reading: Literal["zero", "motor"] = Field(
        "zero",
        description="get_gripper_state()'s 'force': zero = [0, 0] as the real hand reports; "
                    "motor = the simulated finger motors' forces",
    )
    # -- detections (ObjectDetector.vision_cb and the lab's getBlockPose.py)
    detection_rate_hz: float = Field(
        15.0, gt=0, le=1000,
        description="[Hz] at most this many detection messages a second; between messages "
                    "get_detections() returns the last list again, without a time stamp "
                    "(estimate: the 30 fps camera through apriltag_ros)",
    )
    euler_averaging: bool = Field(
        True,
        description="the lab pipeline's block pose: per-face tag poses averaged as position and "
                    "sxyz Euler angles (fact: getBlockPose.py; near the +/-pi wrap this is "
                    "60-120 degrees off); False: our own fused estimate",
    )


class Settings(_Group):
    """All settings of one match."""

    team: Literal["red", "blue"] = Field("blue", description="which side of the arena we play")
    backend: Literal["pybullet", "franka", "franka-sim", "mujoco"] = Field(
        "pybullet", description="robot backend (franka-sim: the franka adapter over an "
                                "emulation of the course API in the simulator; mujoco: the "
                                "arena in MuJoCo, the [mujoco] extra)"
    )
    seed: int = Field(0, ge=0, le=2**31 - 1, description="[1] arena randomisation seed")
    match: MatchSettings = Field(default_factory=MatchSettings, description="match timing")
    arena: ArenaSettings = Field(
        default_factory=ArenaSettings,
        description="arena geometry and randomisation (DESIGN section 1)",
    )
    robot: RobotSettings = Field(
        default_factory=RobotSettings,
        description="fractions of the Panda's limits (DESIGN section 2) and gripper commands",
    )
    offsets: OffsetSettings = Field(
        default_factory=OffsetSettings, description="grasp, place and camera offsets"
    )
    tolerances: ToleranceSettings = Field(
        default_factory=ToleranceSettings, description="IK and grasp-check tolerances"
    )
    strategy: StrategySettings = Field(
        default_factory=StrategySettings, description="the strategy and its parameters"
    )
    sim: SimSettings = Field(
        default_factory=SimSettings, description="PyBullet backend: physics, window and camera"
    )
    safety: SafetySettings = Field(
        default_factory=SafetySettings, description="limits every command is checked against"
    )
    calibration: CalibrationSettings = Field(
        default_factory=CalibrationSettings,
        description="the wrist camera's mount as the controller knows it, and its calibration",
    )
    opponent: OpponentSettings = Field(
        default_factory=OpponentSettings, description="the other team's Panda (head to head)"
    )
    realism: RealismSettings = Field(
        default_factory=RealismSettings,
        description="the simulator's departures from the ideal arena (DESIGN 6): world truth, "
                    "read by the simulator and the report only",
    )
    perception: PerceptionSettings = Field(
        default_factory=PerceptionSettings,
        description="where block detections come from, and our tag detector"
    )
    franka: FrankaSettings = Field(
        default_factory=FrankaSettings, description="franka / franka-sim backends: ROS topics"
    )
    faults: list[str] = Field(
        default_factory=list,
        description="events injected into the simulated world mid-match, each NAME@T[:ARGS] "
                    "(settings.faults): world truth, read by the simulator and the report only",
    )

    @field_validator("faults")
    @classmethod
    def _faults_parse(cls, items: list[str]) -> list[str]:
        try:
            return [f.spec() for f in _faults.parse_all(items)]  # canonical text
        except _faults.FaultError as exc:
            raise ValueError(str(exc)) from None

    @model_validator(mode="before")
    @classmethod
    def _realism_profile(cls, data: Any) -> Any:
        return apply_profile(data)  # the profile fills the realism fields not given

    @model_validator(mode="after")
    def _course_detector_needs_franka(self) -> "Settings":
        if self.perception.source == "course" and self.backend in ("pybullet", "mujoco"):
            raise ValueError("perception.source 'course' needs backend franka or franka-sim "
                             "(the course's ObjectDetector); the pybullet backend takes 'own'")
        return self
