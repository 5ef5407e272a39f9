"""The wrist camera in MuJoCo: the PyBullet camera's intrinsics and mount, OpenCV axes.

One model camera per robot, posed at every frame from an OpenCV-axes world pose (MuJoCo's
cameras look along their -z with +y up: R_mujoco = R_opencv diag(1, -1, -1)). `fovy` is the
vertical field of view, converted from the sensor's horizontal one as for PyBullet. MuJoCo's
image centre is the centre of the pixel grid, (W/2 - 0.5, H/2 - 0.5) in OpenCV's pixel-centre
convention: `app.backends.sim.camera`'s "egl" principal point (checked by the projection test).
Offscreen rendering needs `MUJOCO_GL=egl` (set by `app.backends.mj`); shadows, reflections and
multisampling are off (issue 34: 58-95 ms a 640 x 480 frame on llvmpipe, ten times more with
shadows).
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

from app.backends.mj import params as P
from app.backends.sim.camera import FAR, NEAR, intrinsics, vertical_fov_deg
from states.robot import BackendError

CV_TO_MUJOCO = np.diag([1.0, -1.0, -1.0])  # camera axes: OpenCV's (x right, y down, z ahead)
PRINCIPAL = "egl"  # app.backends.sim.camera.PRINCIPAL_OFFSET's entry MuJoCo's images follow


class MjRenderer:
    """Renders one robot's wrist frames in an MjWorld."""

    def __init__(self, world, team: str, width: int, height: int, hfov_deg: float):
        m = world.model
        self.world = world
        self.width, self.height = width, height
        self.cam = m.camera(f"{team}/wrist").id
        m.cam_fovy[self.cam] = vertical_fov_deg(width, height, hfov_deg)
        m.vis.map.znear = NEAR / m.stat.extent  # MuJoCo's clipping is relative to the extent
        m.vis.map.zfar = FAR / m.stat.extent
        self.K = intrinsics(width, height, hfov_deg, PRINCIPAL)
        self.kind = "mujoco"
        self._renderer = None
        self.option = mujoco.MjvOption()
        self.option.geomgroup[P.COLLISION_GROUP] = 0  # the blocks' boxes: their meshes are drawn

    def _gl(self) -> mujoco.Renderer:
        if self._renderer is None:
            try:
                r = mujoco.Renderer(self.world.model, self.height, self.width)
            except Exception as exc:  # no EGL, no display: say what is missing
                raise BackendError(f"MuJoCo cannot render offscreen ({exc}); it needs "
                                   "MUJOCO_GL=egl and an EGL driver (Mesa)") from exc
            self._renderer = r
        return self._renderer

    def _release(self) -> None:
        """Unbind the GL context from this thread. Head to head each robot renders in its own
        controller thread, and an EGL context still current in a thread that has ended can
        never be made current again (EGL_BAD_ACCESS when the session closes it)."""
        if os.environ.get("MUJOCO_GL") == "egl" and self._renderer is not None:
            from mujoco import egl

            egl.EGL.eglMakeCurrent(egl.EGL_DISPLAY, egl.EGL.EGL_NO_SURFACE,
                                   egl.EGL.EGL_NO_SURFACE, egl.EGL.EGL_NO_CONTEXT)

    def _pose(self, T_world_camera: np.ndarray) -> None:
        d = self.world.data
        d.cam_xpos[self.cam] = T_world_camera[:3, 3]
        d.cam_xmat[self.cam] = (T_world_camera[:3, :3] @ CV_TO_MUJOCO).reshape(-1)

    def render(self, T_world_camera: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB image seen from T_world_camera (OpenCV axes)."""
        r = self._gl()
        self._pose(T_world_camera)
        r.update_scene(self.world.data, camera=self.cam, scene_option=self.option)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX):
            r.scene.flags[flag] = 0
        try:
            return np.ascontiguousarray(r.render())
        finally:
            self._release()

    def render_layers(self, T_world_camera: np.ndarray):
        """(rgb (H, W, 3) uint8, depth (H, W) [m] along the optical axis, MuJoCo body id (H, W)
        int, -1 where nothing is) seen from T_world_camera; for the motion blur."""
        rgb = self.render(T_world_camera)
        r = self._renderer
        try:
            r.enable_depth_rendering()
            depth = np.asarray(r.render(), dtype=np.float64)
            r.disable_depth_rendering()
            r.enable_segmentation_rendering()
            seg = np.asarray(r.render())
            r.disable_segmentation_rendering()
        finally:
            self._release()
        geom = seg[..., 0].astype(np.int64)
        is_geom = (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & (geom >= 0)
        body = np.full(geom.shape, -1, dtype=np.int64)
        body[is_geom] = self.world.model.geom_bodyid[geom[is_geom]]
        return rgb, depth, body

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
