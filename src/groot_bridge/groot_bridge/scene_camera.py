"""One MuJoCo camera as an RGB-D sensor: color, depth in metres and instance labels, rendered offscreen (no ROS).

:class:`SceneCamera` owns its GL context, so it renders in whichever thread calls it — the stand-in's physics
thread in lockstep, a camera thread of its own in realtime (docs/simulation.md) — and from any ``MjData`` of the
model, e.g. a copy of the physics state (:class:`SceneState`) taken when the frame is exposed. It renders what
robosuite's camera observables render (same scene options, the same one-pass color + depth read, robosuite's
depth linearisation; tested pixel for pixel) but labels the segmentation with one table lookup instead of
robosuite's per-pixel Python map, which made the masks cost more than the picture.

Rendering runs without reflections, shadows, skybox and MSAA: about 3x faster under llvmpipe, images nearly
identical.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco  # noqa: E402  (MUJOCO_GL must be set before the import picks a GL backend)

#: robosuite's scene size (MjRenderContext): room for every geom of the largest scenes.
MAX_SCENE_GEOMS = 10000


def gl_context(width: int, height: int):
    """A headless GL context of the backend ``MUJOCO_GL`` names (egl | osmesa), made the way robosuite makes its
    own: the same EGL device (mujoco's own EGL context may pick another device, one that renders textures
    wrongly on this host's Mesa)."""
    backend = os.environ.get("MUJOCO_GL", "egl").lower()
    if backend == "osmesa":
        from robosuite.renderers.context.osmesa_context import OSMesaGLContext
        return OSMesaGLContext(max_width=width, max_height=height, device_id=-1)
    if backend == "egl":
        from robosuite.renderers.context.egl_context import EGLGLContext
        return EGLGLContext(max_width=width, max_height=height, device_id=-1)
    raise ValueError(f"MUJOCO_GL={backend!r}: expected egl or osmesa (headless rendering)")


@dataclass(frozen=True)
class SceneState:
    """What a picture of the scene depends on, copied out of the physics state (cheap: a few hundred floats)."""

    qpos: np.ndarray
    mocap_pos: np.ndarray
    mocap_quat: np.ndarray
    stamp_ns: int = 0     # when the physics was in this state
    step: int = 0

    @classmethod
    def of(cls, data, stamp_ns: int = 0, step: int = 0) -> "SceneState":
        return cls(data.qpos.copy(), data.mocap_pos.copy(), data.mocap_quat.copy(), int(stamp_ns), int(step))


class SceneCamera:
    def __init__(self, model, camera_id: int, width: int, height: int,
                 geom_labels: Optional[np.ndarray] = None) -> None:
        """``model``: the ``mujoco.MjModel`` (shared with the physics; it must not change during a render).
        ``geom_labels``: a label per geom id (uint8, 0 = background) for the instance masks; None renders none."""
        if camera_id < 0 or camera_id >= model.ncam:
            raise ValueError(f"camera id {camera_id}: the model has cameras 0..{model.ncam - 1}")
        if geom_labels is not None and len(geom_labels) != model.ngeom:
            raise ValueError(f"geom labels: expected one per geom ({model.ngeom}), got {len(geom_labels)}")
        self.model, self.camera_id = model, int(camera_id)
        self.width, self.height = int(width), int(height)
        self.geom_labels = None if geom_labels is None else np.asarray(geom_labels, dtype=np.uint8)
        self._context = None          # GL context, MjrContext, scene: made in the thread that renders first
        self._thread: Optional[int] = None
        self._data = None             # private MjData for rendering a SceneState

    def open(self) -> None:
        """Make the GL context and upload the scene (textures, meshes: a few hundred ms, with the GIL held) now
        rather than at the first frame; the calling thread is then the one this camera renders in."""
        if self._context is None:
            self._open()

    def _open(self) -> None:
        model = self.model
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        model.vis.quality.offsamples = 0
        gl = gl_context(self.width, self.height)
        gl.make_current()
        context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, context)
        scene = mujoco.MjvScene(model, maxgeom=MAX_SCENE_GEOMS)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX):
            scene.flags[flag] = 0
        camera = mujoco.MjvCamera()
        camera.type, camera.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, self.camera_id
        option = mujoco.MjvOption()
        option.geomgroup[0] = 0   # collision geoms hidden, visual geoms (group 1) drawn: robosuite's default
        # No sites: invisible in color, but the id pass would draw them over the objects (robosuite shrinks every
        # site to 1e-8 m when it renders segmentation, for the same reason).
        option.sitegroup[:] = 0
        self._context = (gl, context, scene, camera, option, mujoco.MjvPerturb())
        self._thread = threading.get_ident()

    def render(self, data) -> Tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
        """Color (H, W, 3) uint8, depth (H, W) float32 metres along the optical axis and, with ``geom_labels``,
        labels (H, W) uint8 — all top-down (OpenCV) — of ``data`` (an ``MjData`` whose kinematics are current)."""
        if self._context is None:
            self._open()
        elif self._thread != threading.get_ident():
            raise RuntimeError("SceneCamera: a GL context is current in one thread only; render from the thread "
                               "that rendered first (or build a camera per thread)")
        gl, context, scene, camera, option, perturb = self._context
        gl.make_current()   # another camera in this thread may have made its own context current
        viewport = mujoco.MjrRect(0, 0, self.width, self.height)
        mujoco.mjv_updateScene(self.model, data, option, perturb, camera, mujoco.mjtCatBit.mjCAT_ALL, scene)
        mujoco.mjr_render(viewport, scene, context)
        rgb = np.empty((self.height, self.width, 3), np.uint8)
        depth = np.empty((self.height, self.width), np.float32)
        mujoco.mjr_readPixels(rgb, depth, viewport, context)
        labels = None
        if self.geom_labels is not None:
            labels = self._labels(scene, context, viewport)
        return rgb[::-1].copy(), self._metres(depth[::-1]), labels

    def render_state(self, state: SceneState) -> Tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
        """:meth:`render` of a copied physics state, through a private ``MjData`` (the physics' own stays free)."""
        if self._data is None:
            self._data = mujoco.MjData(self.model)
        data = self._data
        data.qpos[:], data.mocap_pos[:], data.mocap_quat[:] = state.qpos, state.mocap_pos, state.mocap_quat
        mujoco.mj_kinematics(self.model, data)   # body, geom and site poses
        mujoco.mj_camlight(self.model, data)     # camera and light poses
        return self.render(data)

    def _labels(self, scene, context, viewport) -> np.ndarray:
        """A second pass with every geom drawn in its id colour, decoded to ``geom_labels`` in one lookup."""
        scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
        scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
        try:
            mujoco.mjr_render(viewport, scene, context)
        finally:
            scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 0
            scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 0
        ids = np.empty((self.height, self.width, 3), np.uint8)
        mujoco.mjr_readPixels(ids, None, viewport, context)
        segment = ids[::-1].astype(np.int32)
        segment = segment[..., 0] + (segment[..., 1] << 8) + (segment[..., 2] << 16)   # scene geom index + 1
        # scene geom index → label of the model geom it draws (non-geom objects, e.g. sites, are background)
        table = np.zeros(scene.ngeom + 1, np.uint8)
        for i in range(scene.ngeom):
            geom = scene.geoms[i]
            if geom.segid >= 0 and geom.objtype == mujoco.mjtObj.mjOBJ_GEOM and 0 <= geom.objid < len(self.geom_labels):
                table[geom.segid + 1] = self.geom_labels[geom.objid]
        segment[segment > scene.ngeom] = 0
        return table[segment]

    def _metres(self, zbuffer: np.ndarray) -> np.ndarray:
        """OpenGL depth buffer (0..1) → metres along the optical axis (robosuite's ``get_real_depth_map``)."""
        extent = self.model.stat.extent
        near, far = self.model.vis.map.znear * extent, self.model.vis.map.zfar * extent
        return (near / (1.0 - zbuffer * (1.0 - near / far))).astype(np.float32)

    def close(self) -> None:
        """Free the GL resources; call from the rendering thread (MuJoCo frees them in the current context)."""
        if self._context is not None:
            gl, context = self._context[:2]
            gl.make_current()
            context.free()
            gl.free()
            self._context = None
