"""One offscreen MuJoCo renderer shared by all observers of a world, with the two render
qualities, and the pixel masks that let a background video be composited into a view.

The background goes in by compositing, not by uploading a skybox texture (an upload costs
3-15 ms per view on this CPU renderer): each view is rendered without the skybox, its depth
buffer read with the colours, and the pixels where nothing was drawn (the sky) or where the
depth equals that of a floor plane take the background frame, the floor blended with DCS's
floor alpha.
"""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import gl_context

QUALITIES = ("fast", "standard")

# A pixel is on a floor plane when its raw depth is within this fraction of the plane's
# along the pixel's ray (measured: floor pixels agree to < 3e-5; at 3e-3, pixels of reacher's
# 2 cm arena walls next to the floor were taken for floor at grazing views).
_FLOOR_DEPTH_TOLERANCE = 3e-4


def check_quality(quality: str) -> str:
    """``quality`` if it is one of QUALITIES; otherwise ValueError listing them."""
    if quality not in QUALITIES:
        raise ValueError(f"unknown render quality {quality!r}; valid qualities: {', '.join(QUALITIES)}")
    return quality


class ViewRenderer:
    """Renders one camera of a model into ``height x width`` RGB (top row first) and depth.

    ``fast`` turns shadows, reflections and multisampling off (~1 ms per 84x84 view on this
    machine's llvmpipe against ~20 ms for ``standard``, DMC's own look). The renderer owns its
    GL context; call it from one thread at a time.
    """

    def __init__(self, model: mujoco.MjModel, height: int, width: int, quality: str = "fast") -> None:
        check_quality(quality)
        self._model = model
        self.height, self.width = height, width
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
        if quality == "fast":
            model.vis.quality.offsamples = 0
        self._gl = gl_context.GLContext(width, height)
        self._gl.make_current()
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=1000)
        if quality == "fast":
            self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), np.uint8)
        self._depth = np.empty((height, width), np.float32)
        extent = float(model.stat.extent)
        self._near = float(model.vis.map.znear) * extent
        self._far = float(model.vis.map.zfar) * extent
        # Pixel centres in [-1, 1], x to the right, y up, top row first.
        self._ndc_x = (2.0 * (np.arange(width) + 0.5) / width - 1.0)[None, :]
        self._ndc_y = (1.0 - 2.0 * (np.arange(height) + 0.5) / height)[:, None]

    def make_current(self) -> None:
        """Binds the GL context to the calling thread (needed once per thread switch)."""
        self._gl.make_current()

    def render(self, data: mujoco.MjData, camera_id: int, skybox: bool = True,
               with_depth: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """Renders ``camera_id`` from ``data`` (its cam_xpos/cam_xmat as they are now).

        Returns a new ``H x W x 3 uint8`` image and, with ``with_depth``, the raw depth buffer
        (reversed: 0 where nothing was drawn), both top row first. The depth array is reused by
        the next call.
        """
        self._camera.fixedcamid = camera_id
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = int(skybox)
        mujoco.mjv_updateScene(self._model, data, self._option, None, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(self._rgb, self._depth if with_depth else None, self._rect, self._context)
        rgb = np.ascontiguousarray(self._rgb[::-1])
        return rgb, (self._depth[::-1] if with_depth else None)

    def background_masks(self, raw_depth: np.ndarray, floor_geoms: list[int], data: mujoco.MjData,
                         floor_alpha: float) -> tuple[np.ndarray, np.ndarray | None]:
        """Where the background goes in the last rendered view: ``(replace, blend)`` boolean
        ``H x W`` masks, ``replace`` where it shows fully (the sky, and the floor planes
        ``floor_geoms`` when ``floor_alpha`` is 0), ``blend`` on the floor planes when
        0 < ``floor_alpha`` < 1 (else None)."""
        sky = raw_depth <= 0.0
        if floor_alpha >= 1.0 or not floor_geoms:
            return sky, None
        floor = self._plane_pixels(raw_depth, floor_geoms, data)
        if floor_alpha <= 0.0:
            return sky | floor, None
        return sky, floor

    def _plane_pixels(self, raw_depth: np.ndarray, plane_geoms: list[int], data: mujoco.MjData) -> np.ndarray:
        """Pixels whose depth is that of one of the planes, ray by ray through the GL camera
        the last render used (so any camera mode and pose is handled)."""
        # Mono rendering uses the average of the two eye cameras (each is ipd/2 to the side).
        cam = mujoco.mjv_averageCamera(self._scene.camera[0], self._scene.camera[1])
        pos = np.asarray(cam.pos, np.float64)
        forward = np.asarray(cam.forward, np.float64)
        up = np.asarray(cam.up, np.float64)
        right = np.cross(forward, up)
        near, top, bottom = float(cam.frustum_near), float(cam.frustum_top), float(cam.frustum_bottom)
        half_width = float(cam.frustum_width) or 0.5 * self.width / self.height * (top - bottom)
        x = (float(cam.frustum_center) + half_width * self._ndc_x).astype(np.float32)     # 1 x W
        y = (0.5 * (top + bottom) + 0.5 * (top - bottom) * self._ndc_y).astype(np.float32)  # H x 1
        n, f = self._near, self._far
        mask = np.zeros(raw_depth.shape, bool)
        for geom in plane_geoms:
            normal = data.geom_xmat[geom].reshape(3, 3)[:, 2]
            offset = float(normal @ (data.geom_xpos[geom] - pos))
            if abs(offset) < 1e-9:
                continue  # the camera is in the plane: it sees the plane edge-on
            # A pixel's ray is near*forward + x*right + y*up; the plane's axis depth d along it
            # is near * offset / (normal . ray). Compare in raw depth: raw = (f n / d - n) / (f - n).
            inverse_depth = (np.float32(near * float(normal @ forward)) + x * np.float32(normal @ right)
                             + y * np.float32(normal @ up)) * np.float32(1.0 / (near * offset))
            plane_raw = (inverse_depth * np.float32(f * n) - np.float32(n)) * np.float32(1.0 / (f - n))
            mask |= (plane_raw > 0) & (np.abs(raw_depth - plane_raw) <= _FLOOR_DEPTH_TOLERANCE * plane_raw)
        return mask

    def close(self) -> None:
        """Frees the GL resources (idempotent)."""
        if self._gl is not None:
            self._gl.make_current()
            self._context.free()
            self._gl.free()
            self._gl = None
