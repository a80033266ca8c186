"""One offscreen MuJoCo renderer shared by all observers of a world, with the two render
qualities, and the pixel masks that let a background video be composited into a view.

The background goes in by compositing, not by uploading a skybox texture (DCS's upload and
render cost 38-49 ms per view on this CPU renderer, the composite 2-3 ms): each view is
rendered without the skybox and with the floor translucent by DCS's floor alpha, its depth
buffer read with the colours; where nothing opaque was drawn, the skybox as DCS textures it
with the video frame (``skybox.sample`` along each pixel's ray) goes in, added through the
floor where a floor plane lies on the ray.
"""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import gl_context

QUALITIES = ("fast", "standard")
# Shadow-map texels per image pixel of DMC's own look: its 2048 map over its default 320-px render.
SHADOW_TEXELS_PER_PIXEL = 2048 / 320


def shadow_map_size(model_size: int, height: int, width: int) -> int:
    """The shadow map ``standard`` renders with: the power of two that keeps DMC's texels per
    image pixel at this image size, never above the model's own. Rendering the map is most of
    a small view's cost on a CPU renderer (a 64x64 view: 2048 -> 512 cuts it ~3x), while the
    pixels stay DMC's but for shadow-edge pixels (tests/test_sim_world.py measures how few)."""
    needed = SHADOW_TEXELS_PER_PIXEL * max(height, width)
    return min(model_size, 1 << max(0, int(np.ceil(np.log2(needed)))))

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
        else:
            model.vis.quality.shadowsize = shadow_map_size(int(model.vis.quality.shadowsize), height, width)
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
        self._skybox_original: tuple[int, np.ndarray] | None = None  # height, texels
        self._rgb = np.empty((height, width, 3), np.uint8)
        self._depth = np.empty((height, width), np.float32)
        extent = float(model.stat.extent)
        self._near = float(model.vis.map.znear) * extent
        self._far = float(model.vis.map.zfar) * extent
        # Pixel centres in [-1, 1], x to the right, y up, top row first.
        self._ndc_x = (2.0 * (np.arange(width) + 0.5) / width - 1.0)[None, :]
        self._ndc_y = (1.0 - 2.0 * (np.arange(height) + 0.5) / height)[:, None]
        self._near_plane: dict[tuple[float, ...], tuple[np.ndarray, np.ndarray]] = {}
        self._last_camera: tuple | None = None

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
        self._last_camera = None
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(self._rgb, self._depth if with_depth else None, self._rect, self._context)
        rgb = np.ascontiguousarray(self._rgb[::-1])
        return rgb, (self._depth[::-1] if with_depth else None)

    def upload_skybox(self, texture: np.ndarray | None) -> None:
        """DCS's way to show a background: set the skybox texture's height to its width (so
        MuJoCo repeats one square face on all six), write ``texture`` (``skybox.texture`` of a
        frame: ``width x width x 3``, flat) there and upload it; None puts back the model's
        own texture and height. Costs milliseconds per call on a CPU renderer, so the
        observers composite instead; this is their reference."""
        model = self._model
        sky = self._skybox_texture()
        start, width = int(model.tex_adr[sky]), int(model.tex_width[sky])
        if self._skybox_original is None:
            height, channels = int(model.tex_height[sky]), int(model.tex_nchannel[sky])
            self._skybox_original = height, model.tex_data[start:start + width * height * channels].copy()
        height, original = self._skybox_original
        if texture is None:
            model.tex_height[sky] = height
            model.tex_data[start:start + original.size] = original
        else:
            if texture.size != width * width * int(model.tex_nchannel[sky]):
                raise ValueError(f"a skybox face is {width} x {width} texels; got {texture.size} values")
            model.tex_height[sky] = width
            model.tex_data[start:start + texture.size] = texture
        self._gl.make_current()
        mujoco.mjr_uploadTexture(model, self._context, sky)

    def _skybox_texture(self) -> int:
        model = self._model
        return next(i for i in range(model.ntex) if int(model.tex_type[i]) == int(mujoco.mjtTexture.mjTEXTURE_SKYBOX))

    @property
    def skybox_width(self) -> int:
        """Width of the model's skybox texture (one cube face)."""
        return int(self._model.tex_width[self._skybox_texture()])

    def _gl_camera(self) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
        """The GL camera of the last render: its position, its right, up and forward axes (rows
        of a 3x3), the near distance, and each pixel column's x (W) and row's y (H) on the near
        plane, float32. A pixel's ray is near*forward + x*right + y*up."""
        if self._last_camera is not None:
            return self._last_camera
        # Mono rendering uses the average of the two eye cameras (each is ipd/2 to the side).
        cam = mujoco.mjv_averageCamera(self._scene.camera[0], self._scene.camera[1])
        near, top, bottom = float(cam.frustum_near), float(cam.frustum_top), float(cam.frustum_bottom)
        key = (near, top, bottom, float(cam.frustum_width), float(cam.frustum_center))
        xy = self._near_plane.get(key)
        if xy is None:  # depends on the frustum only (the camera's fovy, the image size)
            half_width = key[3] or 0.5 * self.width / self.height * (top - bottom)
            xy = ((key[4] + half_width * self._ndc_x).astype(np.float32),
                  (0.5 * (top + bottom) + 0.5 * (top - bottom) * self._ndc_y).astype(np.float32))
            self._near_plane[key] = xy
        (fx, fy, fz), (ux, uy, uz) = cam.forward.tolist(), cam.up.tolist()  # float32 -> float
        right = (fy * uz - fz * uy, fz * ux - fx * uz, fx * uy - fy * ux)  # forward x up
        axes = np.array([right, (ux, uy, uz), (fx, fy, fz)], np.float64)
        self._last_camera = np.asarray(cam.pos, np.float64), axes, near, xy[0], xy[1]
        return self._last_camera

    def _rays(self, basis: np.ndarray | None = None) -> np.ndarray:
        """Each pixel's ray in the last render, in world coordinates or, with ``basis`` (3x3,
        rows: the axes of another frame in world coordinates), in that frame: ``3 x H x W``
        float32. A ray is linear in the pixel's x and y, so each component is one sum of a row
        and a column vector."""
        _, axes, near, x, y = self._gl_camera()
        right, up, forward = axes if basis is None else axes @ basis.T
        out = np.empty((3, self.height, self.width), np.float32)
        near32 = np.float32(near)
        for c in range(3):
            np.add(near32 * np.float32(forward[c]) + x * np.float32(right[c]), y * np.float32(up[c]), out=out[c])
        return out

    def view_directions(self) -> np.ndarray:
        """World direction of each pixel's ray in the last render, ``H x W x 3`` float32 (not
        normalized): what the skybox shows at that pixel. A view of a ``3 x H x W`` array,
        so that each component is contiguous."""
        return np.moveaxis(self._rays(), 0, -1)

    def background_masks(self, raw_depth: np.ndarray, floor_geoms: list[int],
                         data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Where the skybox shows in the last render, made with the floor material translucent
        as DCS makes it (a translucent floor writes no depth): ``(sky, floor)`` boolean ``H x W``
        masks, ``floor`` where the skybox shows through a floor plane, ``sky`` where it shows
        alone. With an opaque floor ``floor`` is empty. The rays are made in each plane's frame
        from the last render's camera."""
        empty = raw_depth <= 0.0
        if not floor_geoms or not empty.any():
            return empty, np.zeros_like(empty)
        floor = self._plane_hits(floor_geoms, data)
        floor &= empty
        return empty & ~floor, floor

    def _plane_hits(self, plane_geoms: list[int], data: mujoco.MjData) -> np.ndarray:
        """Which pixels' rays from the camera of the last render meet one of the planes within
        its extent (size 0: unbounded) from its front side; the renderer culls a plane seen
        from behind. ``H x W`` boolean."""
        pos = self._gl_camera()[0]
        hits = np.zeros((self.height, self.width), bool)
        for geom in plane_geoms:
            frame = data.geom_xmat[geom].reshape(3, 3)
            origin = data.geom_xpos[geom]
            height = float(frame[:, 2] @ (pos - origin))
            if height <= 1e-9:
                continue  # behind the plane, or in it (edge-on)
            local = self._rays(frame.T)  # the rays in the plane's frame
            inside = local[2] < 0
            t = np.divide(np.float32(height), -local[2], out=np.zeros_like(local[2]), where=inside)
            offset = (pos - origin) @ frame
            for axis in (0, 1):
                half = float(self._model.geom_size[geom][axis])
                if half > 0:
                    inside &= np.abs(np.float32(offset[axis]) + t * local[axis]) <= np.float32(half)
            hits |= inside
        return hits

    def close(self) -> None:
        """Frees the GL resources (idempotent)."""
        if self._gl is not None:
            self._gl.make_current()
            self._context.free()
            self._gl.free()
            self._gl = None
