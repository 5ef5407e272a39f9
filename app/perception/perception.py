"""Perception: camera frames in, block detections out (the course's ObjectDetector, fused).

`update(frame)` detects the tags, estimates every block seen in the frame and returns those
raw per-frame detections; it also feeds the block's track and, for blocks on the turntable,
the turntable tracker. `blocks(now)` returns the fused, confirmed blocks: seen in at least
`min_frames` agreeing frames and inside one of the arena's regions (others are ghosts, or in
the gripper, and are not acted on). Poses are in the robot base frame; a block's frame is the
one its tags define (tags.T_block_tag), so faces keep their meaning; `canonical_pose` gives
the symmetric twin with z up when only the cube's shape matters.

The camera mount: a frame arrives with the camera pose the backend computed from the mount it
believes (`T_ee_camera`). After a self-calibration (`calibration_view` frames into
`calibrate`, see `handeye`) every later frame's camera pose is corrected to the estimated mount
before anything is detected or tracked.
"""

from __future__ import annotations

import dataclasses
import math
from collections import defaultdict

import numpy as np

from app.perception.detect import DEFAULT_REFINE, TagDetector
from app.perception.fuse import BlockEstimate, BlockTrack, estimate_block, rotate_about
from app.perception.handeye import (MountEstimate, Prior, View, focal_corrected, solve_mount,
                                    with_correction)
from app.perception.regions import Regions
from app.perception.turntable import TurntableTracker
from states.robot import CameraFrame
from app.tags import DYNAMIC_BLOCKS, block_name, block_of, team_static_blocks
from motion import kinematics, panda
from settings.model import ArenaSettings
from states.blackboard import Detection

GHOST_Z_TOL = 0.03  # [m] a block centre this far below / above a region's resting heights is out
CONFIDENCE_PX = 1.5  # [px] reprojection error at which confidence drops to exp(-1)
# [s] a turntable block seen again after this long out of view gets a new track: its old
# estimates, turned on by the fitted speed over most of a turn, are off by centimetres
STALE_TURNTABLE_S = 20.0
MAX_BLOCK = 15  # [1] highest block number in the arena (tags with larger ids are ignored)
# A turntable block predicted well inside the image, at a distance its tags are read from,
# but not detected in UNSEEN_FRAMES frames in a row is gone (taken): forgotten, when asked.
UNSEEN_FRAMES = 2  # [frames]
UNSEEN_MARGIN_PX = 60.0  # [px] the predicted centre this far inside every image border
UNSEEN_RANGE = (0.15, 0.60)  # [m] camera-to-block distances at which a miss counts


def detector_from_settings(settings, refine: str | None = None) -> TagDetector:
    """The tag detector `settings.perception` chooses (`refine` overrides corner_refine)."""
    ps, a = settings.perception, settings.arena
    return TagDetector(a.tag_size, a.block_size, ps.corner_refine if refine is None else refine,
                       ps.detector, ps.apriltag_decimate, ps.apriltag_threads, ps.undistort)


def _confidence(est: BlockEstimate, frames: int, in_region: bool) -> float:
    c = (1.0 - 0.5**frames) * math.exp(-((est.rms_px / CONFIDENCE_PX) ** 2))
    return float(c if in_region else 0.5 * c)


class Perception:
    """Tag detection, per-block fusion over frames, and the turntable tracker, for one team."""

    def __init__(self, arena: ArenaSettings, team: str, refine: str = DEFAULT_REFINE,
                 forget_unseen: bool = False, T_ee_camera: np.ndarray | None = None,
                 detector: TagDetector | None = None):
        """`forget_unseen`: drop a turntable block that should be in view but is not (another
        robot took it); off alone, where nothing else takes blocks. `T_ee_camera`: the mount
        the frames' camera poses were computed with (default: the nominal one). `detector`:
        the tag detector (default: OpenCV's with corner refinement `refine`)."""
        self.arena = arena
        self.forget_unseen = forget_unseen
        self._unseen: dict[str, int] = {}  # [frames] in a row a tracked block was missed in view
        self.team = team
        self.regions = Regions(arena, team)
        self.detector = (TagDetector(arena.tag_size, arena.block_size, refine)
                         if detector is None else detector)
        self.turntable = TurntableTracker(self.regions.turntable_centre, arena.turntable_speed)
        self._tracks: dict[int, BlockTrack] = {}
        # (4, 4) the mount the frames' camera poses were computed with (the backend's belief)
        self.T_ee_camera_believed = np.array(panda.T_EE_CAMERA if T_ee_camera is None
                                             else T_ee_camera, dtype=float)
        self.T_ee_camera = self.T_ee_camera_believed.copy()  # the mount in use
        self._correction = np.eye(4)  # T_believedcamera_camera: applied to every frame
        self.focal_correction = 0.0  # [1] the focal lengths in use over the frames' own, - 1
        self.calibration: MountEstimate | None = None

    @classmethod
    def from_settings(cls, settings, refine: str | None = None, forget_unseen: bool = False,
                      believed: np.ndarray | None = None) -> "Perception":
        """For a match: the tag detector of `perception.*` (`refine` overrides its
        corner_refine), the backend's believed mount (`believed`, default the nominal one plus
        offsets.camera_*), in use with the settings' calibration correction (from
        `python -m app calibrate`)."""
        o, cs = settings.offsets, settings.calibration
        if believed is None:
            believed = np.array(panda.T_EE_CAMERA, dtype=float)
            believed[:3, 3] += (o.camera_x, o.camera_y, o.camera_z)
        detector = detector_from_settings(settings, refine)
        p = cls(settings.arena, settings.team, detector.refine, forget_unseen,
                T_ee_camera=believed, detector=detector)
        p.use_mount(with_correction(believed, cs.translation, cs.rotation_deg))
        p.focal_correction = cs.focal_correction
        return p

    # --- the camera mount ------------------------------------------------------------------
    def use_mount(self, T_ee_camera: np.ndarray) -> None:
        """Use this camera mount (TCP frame) for every later frame."""
        self.T_ee_camera = np.array(T_ee_camera, dtype=float)
        self._correction = np.linalg.inv(self.T_ee_camera_believed) @ self.T_ee_camera

    def corrected(self, frame: CameraFrame) -> CameraFrame:
        """The frame with its camera pose moved from the believed mount to the one in use, and
        its focal lengths corrected as calibrated."""
        if self.focal_correction != 0.0:
            frame = dataclasses.replace(frame, K=focal_corrected(np.asarray(frame.K, float),
                                                                  self.focal_correction))
        if np.allclose(self._correction, np.eye(4)):
            return frame
        return dataclasses.replace(frame, T_base_camera=frame.T_base_camera @ self._correction)

    def calibration_view(self, frame: CameraFrame, q: np.ndarray | None = None) -> View | None:
        """A frame as a calibration view (the TCP pose, the measured joints `q` it came from
        when given, and the tags of this team's static blocks), None when it shows none of
        them. Nothing is tracked."""
        own = set(team_static_blocks(self.team))
        tags = tuple((t, c) for t, c in self.detector.frame_corners(frame)
                     if block_of(t)[0] in own)
        if not tags:
            return None
        T_base_ee = frame.T_base_camera @ np.linalg.inv(self.T_ee_camera_believed)
        return View(T_base_ee, np.asarray(frame.K, float), tags,
                    None if q is None else np.asarray(q, float).copy())

    def calibrate(self, views: list[View], height_sigma: float,
                  extra: dict[int, Prior] | None = None, joint_sigma: float = 0.0,
                  focal_sigma: float = 0.0) -> MountEstimate:
        """Estimate the mount from the views (this team's static blocks rest on their platform:
        centre height known within height_sigma [m]; `extra` adds known targets; joint_sigma
        [rad] > 0 fits the encoder offsets of joints 2-6 too, for views that carry their
        joints; focal_sigma [1] > 0 fits the camera's focal length too, a fraction of the
        published one: observable when the views are taken from different distances), use
        them from now on and forget what was tracked under the old ones. Raises
        CalibrationError."""
        z = self.arena.platform_height + self.arena.block_size / 2
        priors = {b: Prior((math.nan, math.nan, z), (math.inf, math.inf, height_sigma))
                  for b in team_static_blocks(self.team)}
        priors.update(extra or {})
        est = solve_mount(views, self.T_ee_camera, priors, self.arena.tag_size,
                          self.arena.block_size, kinematics.forward, joint_sigma, focal_sigma)
        self.calibration = est
        self.use_mount(est.T_ee_camera)
        self.focal_correction = est.focal_correction
        self.reset()
        return est

    # --- per frame ---------------------------------------------------------------------------
    def estimate(self, frame: CameraFrame) -> list[BlockEstimate]:
        """This frame's block estimates, no state changed."""
        by_block = defaultdict(list)
        for o in self.detector.detect(self.corrected(frame)):
            if o.block <= MAX_BLOCK:
                by_block[o.block].append(o)
        return [estimate_block(obs, self.regions, self.arena.tag_size, self.arena.block_size)
                for _, obs in sorted(by_block.items())]

    def update(self, frame: CameraFrame,
               estimates: list[BlockEstimate] | None = None) -> list[Detection]:
        """Detect the blocks in a frame, add them to their tracks; returns this frame's raw ones.

        `estimates`: this frame's block estimates from elsewhere (the course's detector,
        perception.source = course) instead of our detector's."""
        out = self.add(self.estimate(frame) if estimates is None else estimates)
        if self.forget_unseen:
            self._forget_vanished(self.corrected(frame), {d.name for d in out})
        return out

    def add(self, estimates: list[BlockEstimate]) -> list[Detection]:
        """Add one frame's block estimates (ours, or the course detector's) to their tracks and
        the turntable tracker; returns them as raw detections."""
        out = []
        for est in estimates:
            old = self._tracks.get(est.block)
            if (old is not None and est.t - old.last_t > STALE_TURNTABLE_S
                    and self.regions.on_turntable(est.T_base_block[:3, 3])):
                self.forget(block_name(est.block))  # seen again after a turn: start afresh
            track = self._tracks.setdefault(est.block, BlockTrack(est.block))
            if est.t < track.last_t:
                continue  # frames out of order: keep the track in time order
            track.add(est)
            name = block_name(est.block)
            p = est.T_base_block[:3, 3]
            if self.regions.on_turntable(p) and est.resting:
                self.turntable.add(name, est.t, est.T_base_block)
            in_region = self.regions.locate(p, GHOST_Z_TOL) is not None
            out.append(self._detection(est, 1, in_region))
        return out

    def _in_view(self, frame: CameraFrame, p_base: np.ndarray) -> bool:
        """Whether a point is well inside the frame, at a distance its tags are read from."""
        T_camera_base = np.linalg.inv(frame.T_base_camera)
        pc = T_camera_base[:3, :3] @ p_base + T_camera_base[:3, 3]
        if not UNSEEN_RANGE[0] <= float(np.linalg.norm(pc)) <= UNSEEN_RANGE[1] or pc[2] <= 0:
            return False
        u, v, w = frame.K @ pc
        h, wd = frame.image.shape[:2]
        m = UNSEEN_MARGIN_PX
        return m <= u / w <= wd - m and m <= v / w <= h - m

    def _forget_vanished(self, frame: CameraFrame, seen: set[str]) -> None:
        """Forget the turntable blocks predicted in view but missed UNSEEN_FRAMES in a row."""
        for name in list(self.turntable.names):
            if name in seen:
                self._unseen.pop(name, None)
                continue
            try:
                T, _ = self.turntable.predict(name, frame.t)
            except (KeyError, ValueError):
                continue
            if not self._in_view(frame, T[:3, 3]):
                continue
            self._unseen[name] = self._unseen.get(name, 0) + 1
            if self._unseen[name] >= UNSEEN_FRAMES:
                self.forget(name)

    # --- fused -------------------------------------------------------------------------------
    def _rotating(self, T: np.ndarray):
        if self.regions.on_turntable(T[:3, 3]):
            return self.regions.turntable_centre, self.turntable.omega
        return None

    def _detection(self, est: BlockEstimate, frames: int, in_region: bool) -> Detection:
        return Detection(
            name=block_name(est.block), block=est.block,
            kind="dynamic" if est.block in DYNAMIC_BLOCKS else "static",
            T_base_block=est.T_base_block, t=est.t, tags=est.tags, frames=frames,
            confidence=_confidence(est, frames, in_region),
        )

    def track(self, name: str) -> Detection | None:
        """The fused estimate of one block (confirmed or not), at its newest frame's time."""
        for block, tr in self._tracks.items():
            if block_name(block) == name:
                f = tr.fused(tr.last_t, self._rotating)
                if f is None:
                    return None
                est, frames = f
                in_region = self.regions.locate(est.T_base_block[:3, 3], GHOST_Z_TOL) is not None
                return self._detection(est, frames, in_region)
        return None

    def blocks(self, now: float | None = None, min_frames: int = 2,
               max_age: float = math.inf) -> dict[str, Detection]:
        """Confirmed blocks by name: >= min_frames agreeing frames, inside a region, and (with
        `now` [s]) seen within max_age [s]. Poses at each block's newest frame; use
        `predict` for a turntable block's pose at another time."""
        out = {}
        for block, tr in self._tracks.items():
            if now is not None and now - tr.last_t > max_age:
                continue
            d = self.track(block_name(block))
            if d is None or d.frames < min_frames:
                continue
            if self.regions.locate(d.T_base_block[:3, 3], GHOST_Z_TOL) is None:
                continue
            out[d.name] = d
        return out

    def predict(self, name: str, t: float) -> tuple[np.ndarray, float]:
        """(T_base_block at time t, 1-sigma [m]) of a turntable block (TurntableTracker)."""
        return self.turntable.predict(name, t)

    def predict_from(self, detection: Detection, t: float) -> np.ndarray:
        """T_base_block at time t of a turntable block from one detection alone (not its
        track): its pose in that frame, turned on at the measured speed. The track fits every
        block's phase over the last 12 s of frames (turntable.WINDOW_S): one new frame moves
        its prediction little, or not at all where the fit drops it as an outlier, while a
        close look's own frame says where the block is now."""
        return rotate_about(detection.T_base_block, self.regions.turntable_centre,
                            self.turntable.omega * (t - detection.t))

    def turntable_speed(self, recent_s: float | None = None) -> tuple[float, float] | None:
        """([rad/s] the turntable's measured angular velocity, its 1-sigma), None before the
        tracker has a fit (the configured speed is only its prior). With `recent_s`, over the
        last recent_s [s] of samples only (None when they span too little)."""
        if recent_s is not None:
            return self.turntable.recent_omega(recent_s)
        if not self.turntable.fitted:
            return None
        return self.turntable.omega, self.turntable.omega_sigma

    def forget_turntable(self) -> None:
        """Drop every turntable block's track (after a stall its history misleads)."""
        for name in self.turntable.names:
            self.forget(name)

    def forget(self, name: str) -> None:
        """Drop everything known about a block (it was picked, or its estimate is doubted)."""
        for block in [b for b in self._tracks if block_name(b) == name]:
            del self._tracks[block]
        self.turntable.forget(name)
        self._unseen.pop(name, None)

    def reset(self) -> None:
        self._tracks.clear()
        for name in self.turntable.names:
            self.turntable.forget(name)
