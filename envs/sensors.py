"""Sensor noise models of the simulated robot: a 200 Hz IMU, a 10 Hz RTK-like GNSS and the camera renderer.

All noise comes from a ``np.random.Generator`` passed in. The IMU integrates (averages) the physics substeps
of each sample period, as a real IMU's anti-alias filter does, then adds a constant bias (drawn once per
trial) and white noise. The GNSS reports the antenna (base_link origin) in WGS-84 around a geodetic origin.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass

import cv2
import numpy as np

from stability_nav.errors import RenderError
from stability_nav.geo import enu_to_geodetic


@dataclass(frozen=True)
class ImuNoise:
    """IMU noise (per-sample white noise std and bias std, drawn once per trial).

    Defaults are MEMS-grade (SwiftNav Duro's Bosch BMI160-class IMU): gyro noise 0.007 deg/s/sqrt(Hz)
    at 200 Hz ~ 0.002 rad/s per sample, accel ~ 180 ug/sqrt(Hz) ~ 0.025 m/s^2 per sample.

    Attributes:
        gyro_std_radps: White noise std per sample (rad/s).
        accel_std_mps2: White noise std per sample (m/s^2).
        gyro_bias_std_radps: Std of the constant gyro bias (rad/s).
        accel_bias_std_mps2: Std of the constant accel bias (m/s^2).
    """

    gyro_std_radps: float = 0.002
    accel_std_mps2: float = 0.025
    gyro_bias_std_radps: float = 0.001
    accel_bias_std_mps2: float = 0.02


@dataclass(frozen=True)
class GpsNoise:
    """RTK-like GNSS noise.

    Attributes:
        horizontal_std_m: White noise std east/north (m).
        vertical_std_m: White noise std up (m).
        origin_lat_deg, origin_lon_deg, origin_alt_m: Geodetic origin of the ENU world frame.
    """

    horizontal_std_m: float = 0.02
    vertical_std_m: float = 0.04
    origin_lat_deg: float = 33.2098
    origin_lon_deg: float = -87.5692
    origin_alt_m: float = 70.0


class ImuModel:
    """Turns averaged gyro/accel substeps into noisy samples.

    The white noise is drawn from ``rng`` in blocks of :attr:`BLOCK` samples (6 standard normals each: gyro xyz,
    then accel xyz), the same values in the same order as one draw per sample, at a fraction of the cost.
    """

    BLOCK = 256

    def __init__(self, noise: ImuNoise, rng: np.random.Generator) -> None:
        self._noise = noise
        self._rng = rng
        self._gyro_bias = rng.normal(0.0, noise.gyro_bias_std_radps, 3)
        self._accel_bias = rng.normal(0.0, noise.accel_bias_std_mps2, 3)
        self._bias = np.concatenate([self._gyro_bias, self._accel_bias])
        self._scale = np.repeat([noise.gyro_std_radps, noise.accel_std_mps2], 3)
        self._white = np.empty((0, 6))
        self._i = 0

    def _next_white(self) -> np.ndarray:
        """(6,) white noise of the next sample."""
        if self._i == len(self._white):
            self._refill()
        w = self._white[self._i]
        self._i += 1
        return w

    def _refill(self) -> None:
        self._white = self._rng.standard_normal((self.BLOCK, 6)) * self._scale
        self._i = 0

    def sample(self, gyro_mean: np.ndarray, accel_mean: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Noisy (gyro (3,) rad/s, accel (3,) m/s^2) from the true means over the sample period."""
        w = self._next_white()
        return gyro_mean + self._gyro_bias + w[:3], accel_mean + self._accel_bias + w[3:]

    def sample_mean(self, mean: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`sample` of the (6,) true means (gyro xyz, accel xyz) in one array: the same values; the two
        results are views of one new array."""
        s = mean + self._bias + self._next_white()
        return s[:3], s[3:]

    def sample_means(self, means: np.ndarray) -> np.ndarray:
        """(m, 6) noisy samples of (m, 6) true means, one row per sample in time order: the values of ``m``
        :meth:`sample_mean` calls."""
        m = len(means)
        rows = []
        while m > 0:
            if self._i == len(self._white):
                self._refill()
            take = min(m, len(self._white) - self._i)
            rows.append(self._white[self._i : self._i + take])
            self._i += take
            m -= take
        white = rows[0] if len(rows) == 1 else np.concatenate(rows)
        return means + self._bias + white


class GpsModel:
    """Turns true ENU positions into noisy WGS-84 fixes."""

    def __init__(self, noise: GpsNoise, rng: np.random.Generator) -> None:
        self._noise = noise
        self._rng = rng

    def fix(self, enu_m: np.ndarray) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of a noisy fix at true ENU position ``enu_m`` (3,)."""
        n = self._noise
        enu = enu_m + self._rng.normal(0.0, 1.0, 3) * (n.horizontal_std_m, n.horizontal_std_m, n.vertical_std_m)
        lat, lon, alt = enu_to_geodetic(enu, (n.origin_lat_deg, n.origin_lon_deg, n.origin_alt_m))
        return float(lat), float(lon), float(alt)

    def covariance(self) -> np.ndarray:
        """(9,) row-major ENU position covariance (m^2), as NavSatFix diagonal-known."""
        n = self._noise
        return np.diag([n.horizontal_std_m**2, n.horizontal_std_m**2, n.vertical_std_m**2]).ravel()


# ---------------------------------------------------------------------- exposure motion blur

#: Blurs shorter than this (px) are not applied: the frame is the sharp render.
BLUR_MIN_PX = 0.5


def motion_blur_kernel(shift_px: np.ndarray) -> np.ndarray | None:
    """Correlation kernel of a linear motion blur: the image content moved by ``shift_px`` during the exposure.

    ``cv2.filter2D(frame_at_exposure_end, -1, kernel)`` averages the frame shifted back along the path, i.e.
    the content at ``s * shift_px`` ahead for ``s`` in [0, 1], so the smear runs from where the content was when
    the shutter opened to where it is at the end (a global shutter with a box exposure profile).

    Args:
        shift_px: (2,) image motion (du right, dv down) in px over the exposure.

    Returns:
        (k, k) float32 kernel summing to 1 (k odd, ``k >= 2 |shift| + 1``), or None below :data:`BLUR_MIN_PX`.
    """
    shift = np.asarray(shift_px, np.float64).reshape(2)
    length = float(np.hypot(*shift))
    if not np.isfinite(length) or length < BLUR_MIN_PX:
        return None
    half = int(np.ceil(np.abs(shift).max()))
    k = 2 * half + 1
    n = max(2, int(np.ceil(length * 4)))  # samples along the path, bilinearly splatted onto the grid
    s = np.linspace(0.0, 1.0, n)
    u, v = half + s * shift[0], half + s * shift[1]
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = u - u0, v - v0
    kernel = np.zeros((k, k), np.float64)
    for du, dv, w in ((0, 0, (1 - fu) * (1 - fv)), (1, 0, fu * (1 - fv)), (0, 1, (1 - fu) * fv), (1, 1, fu * fv)):
        np.add.at(kernel, (np.clip(v0 + dv, 0, k - 1), np.clip(u0 + du, 0, k - 1)), w)
    return (kernel / kernel.sum()).astype(np.float32)


def apply_motion_blur(image: np.ndarray, shift_px: np.ndarray) -> np.ndarray:
    """``image`` ((H, W) or (H, W, C) uint8) blurred by :func:`motion_blur_kernel`; the image itself when the
    blur is below :data:`BLUR_MIN_PX`. Borders replicate the edge pixels."""
    kernel = motion_blur_kernel(shift_px)
    if kernel is None:
        return image
    base = image
    flipped = image.ndim == 3 and image.strides[2] < 0  # e.g. LabelRenderer's RGB view of a BGR buffer
    if flipped:
        base = image[:, :, ::-1]
    out = cv2.filter2D(np.ascontiguousarray(base), -1, kernel, borderType=cv2.BORDER_REPLICATE)
    return out[:, :, ::-1] if flipped else out


def rotation_blur_px(R_open: np.ndarray, R_close: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(2,) image motion (du right, dv down) in px at the principal point over an exposure.

    Args:
        R_open, R_close: (3, 3) camera-to-world rotations when the shutter opens and closes, in MuJoCo's camera
            convention (x right, y up, looking along -z).
        K: (3, 3) intrinsics (px).

    A camera turned by the small rotation vector ``r`` (its own axes) moves a fixed point at the principal point
    by ``(fx r_y, fy r_x)`` px; the camera's translation, which moves the image by f v / distance (a few px/s
    for a marker metres away), and the roll about the optical axis, which is zero at the principal point, are
    left out.
    """
    R = np.asarray(R_open, np.float64).reshape(3, 3).T @ np.asarray(R_close, np.float64).reshape(3, 3)
    angle = float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    r = axis * (0.5 if angle < 1e-9 else angle / (2 * np.sin(angle)))
    return np.array([K[0, 0] * r[1], K[1, 1] * r[0]])


#: MUJOCO_GL values MuJoCo accepts for offscreen rendering.
GL_BACKENDS = ("egl", "osmesa", "glfw")

#: Render cells per side of a visual plane in the label camera's GL context. MuJoCo tessellates a plane into
#: cells of its third size (0.1 m: MuJoCo's maximum 200 x 200 grid on the 120 m ground); under the headlight
#: (directional, per-vertex lighting) a flat plane shades the same on a coarse grid, within 1 grey level, and
#: Mesa's software rasteriser renders a 640x480 frame in about half the time.
PLANE_RENDER_CELLS = 12

#: Largest difference (grey levels) of the synthesised sky from the rasterised skybox (bin rounding, JPEG-sized).
SKY_TOLERANCE = 6

#: Bins of the sky colour table over sin(elevation) in [-1, 1], and the coarse ray grid (px) of the sky colours.
_SKY_BINS = 1025
_SKY_GRID_PX = 8


@dataclass(frozen=True)
class SkyView:
    """What a frame's synthesised sky is made of: the renderer's colour table and the frame's view rays.

    Attributes:
        table: (bins, 3) uint8 RGB skybox colour per sin(elevation) bin.
        rays: Three (rows, cols) grids (near-plane, right and up weights of each coarse pixel's unit view ray),
            fixed per frustum.
        axes_z: World z components of the camera's forward, right and up vectors at the frame.
    """

    table: np.ndarray
    rays: tuple[np.ndarray, np.ndarray, np.ndarray]
    axes_z: tuple[float, float, float]

    def colours(self) -> np.ndarray:
        """(rows, cols, 3) uint8 RGB sky colour of each view ray, GL row order (bottom first)."""
        return self.table[_sky_bin(_sin_elevation(self.rays, self.axes_z))]


def _sin_elevation(rays: tuple[np.ndarray, np.ndarray, np.ndarray], axes_z: tuple[float, float, float]) -> np.ndarray:
    """(rows, cols) sine of the elevation angle of each view ray (see :class:`SkyView`)."""
    a, xg, yg = rays
    fwd_z, right_z, up_z = axes_z
    return fwd_z * a + right_z * xg + up_z * yg


def _sky_bin(sin_elevation: np.ndarray) -> np.ndarray:
    return np.clip(((sin_elevation + 1) * 0.5 * (_SKY_BINS - 1) + 0.5).astype(np.intp), 0, _SKY_BINS - 1)


@dataclass(frozen=True)
class RawFrame:
    """A label-camera frame as read back from GL, not yet developed (see :meth:`develop`).

    Attributes:
        gl_pixels: GL row order (bottom row first), the sky not yet filled in: (H, W, 4) uint8 BGRA, alpha 0
            where nothing was drawn (what the renderer reads back from a single-sample buffer, in one call), or
            (H, W, 3) uint8 RGB with ``sky_mask`` (``mjr_readPixels``, for a multisampled buffer).
        sky_mask: (H, W) uint8, 255 where nothing was drawn (the depth buffer at its clear value), with RGB
            pixels and a synthesised sky; else None.
        sky: The frame's sky colours on a coarse grid of its view rays (every 8th pixel; :class:`SkyView`, looked
            up when the frame develops); None when the renderer rasterises the skybox.
    """

    gl_pixels: np.ndarray
    sky_mask: np.ndarray | None = None
    sky: SkyView | None = None

    def develop(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB, as :meth:`LabelRenderer.render` returns it: the sky filled in, top row first,
        a channel-reversed view of a new BGR array. Uses nothing but this frame, so any thread may call it
        (the bag's writer thread does, beside the JPEG encoding)."""
        px = self.gl_pixels
        h, w = px.shape[:2]
        sky = None if self.sky is None else cv2.resize(self.sky.colours(), (w, h), interpolation=cv2.INTER_LINEAR)
        if px.shape[2] == 4:
            bgr = cv2.cvtColor(px, cv2.COLOR_BGRA2BGR)
            if sky is not None:
                cv2.copyTo(
                    cv2.cvtColor(sky, cv2.COLOR_RGB2BGR), cv2.compare(cv2.extractChannel(px, 3), 0, cv2.CMP_EQ), bgr
                )
            return cv2.flip(bgr, 0)[:, :, ::-1]
        if sky is not None and self.sky_mask is not None:
            cv2.copyTo(sky, self.sky_mask, px)
        return cv2.cvtColor(cv2.flip(px, 0), cv2.COLOR_RGB2BGR)[:, :, ::-1]


class LabelRenderer:
    """Offscreen renderer of a label camera: ``mujoco.Renderer``'s pixels, drawn cheaply.

    The pixels are those of a plain ``mujoco.Renderer`` with shadows and reflections off: the scene within
    1 grey level (where the fine plane grid rounds differently), the sky within :data:`SKY_TOLERANCE` grey
    levels. Three things make a frame cheap under Mesa's software rasteriser:

    - the visual planes' meshes are built with :data:`PLANE_RENDER_CELLS` cells per side (the model itself is
      left unchanged);
    - the skybox is not rasterised (about half of a 640x480 frame's cost): the pixels nothing was drawn on
      (alpha 0, or the depth buffer at its clear value) are filled with the skybox's own colours, looked up by
      each pixel's elevation angle in a table measured from one frame rendered with the skybox on (the
      gradient skybox depends on elevation only). ``synthetic_sky=False`` rasterises the skybox;
    - a single-sample offscreen buffer is read back in one ``glReadPixels`` call as BGRA, the rasteriser's
      own layout, whose alpha is 0 exactly where nothing was drawn: no depth read-back and no conversion to RGB
      on the stepping thread (0.9 ms of a 640x480 frame's 2.6 ms of render and read-back);
    - a GL context may be borrowed (``gl_context``, e.g. :func:`thread_gl_context`): Mesa then compiles its
      shaders once for all the renderers made on it, instead of once per renderer (about 0.3 s each), which a
      worker recording trial after trial pays otherwise.

    Args:
        model: The model (its ``visual/global`` offscreen buffer must hold ``width`` x ``height``).
        height, width: Image size (px).
        synthetic_sky: Fill the sky in instead of rasterising the skybox.
        gl_context: A current-able ``mujoco.gl_context.GLContext`` to draw on, left open by :meth:`close`;
            None: the renderer makes its own and frees it on :meth:`close`.

    The interface is ``mujoco.Renderer``'s (``update_scene``, ``render``, ``close``, ``scene``), with
    :meth:`upload_hfield` / :meth:`upload_texture` for model data changed after construction, and
    :meth:`begin` / :meth:`finish` to split a frame so the rasteriser draws while the caller steps the physics.
    """

    def __init__(self, model, height: int, width: int, *, synthetic_sky: bool = True, gl_context=None) -> None:
        import mujoco
        from mujoco import gl_context as gl

        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(
                f"Image {width}x{height} exceeds the model's offscreen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight} (<visual><global offwidth offheight>)."
            )
        self._model = model
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._scene = mujoco.MjvScene(model=model, maxgeom=10000)
        self._cameras: dict[int | str, mujoco.MjvCamera] = {}
        self._mjr_context = None
        self._owns_gl = gl_context is None and gl.GLContext is not None
        self._gl_context = gl.GLContext(width, height) if self._owns_gl else gl_context
        planes = np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)
        grid = model.geom_size[planes, 2].copy()
        coarse = 2 * model.geom_size[planes, :2].max(axis=1) / PLANE_RENDER_CELLS
        model.geom_size[planes, 2] = np.maximum(grid, coarse)
        try:  # the GL context builds the plane meshes now; the model gets its own values back
            if self._gl_context is not None:
                self._gl_context.make_current()
            self._mjr_context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr_context)
            self._mjr_context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        except BaseException:
            self.close()
            raise
        finally:
            model.geom_size[planes, 2] = grid
        self._gl_rgb = np.empty((height, width, 3), dtype=np.uint8)
        flags = self._scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        has_sky = bool(np.any(model.tex_type == mujoco.mjtTexture.mjTEXTURE_SKYBOX))
        self._synthetic_sky = synthetic_sky and has_sky
        self._depth = np.empty((height, width), dtype=np.float32) if self._synthetic_sky else None
        self._sky_table: np.ndarray | None = None  # (bins, 3) RGB per elevation bin, from the first frame
        self._ray_grids: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._begun = False  # a begin() not yet finished
        if self._synthetic_sky:
            flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False

    @property
    def scene(self):
        return self._scene

    def _make_current(self) -> None:
        """Make the GL context current on this thread with this renderer's offscreen buffer bound (another
        renderer on a borrowed context may have bound its own)."""
        import mujoco

        if self._gl_context is not None:
            self._gl_context.make_current()
        if not self._owns_gl:
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr_context)

    def upload_hfield(self, hfield_id: int = 0) -> None:
        """Upload the model's height field ``hfield_id`` (after its data changed) to this renderer's GL context."""
        import mujoco

        self._make_current()
        mujoco.mjr_uploadHField(self._model, self._mjr_context, int(hfield_id))

    def upload_texture(self, tex_id: int) -> None:
        """Upload the model's texture ``tex_id`` (after its data changed) to this renderer's GL context."""
        import mujoco

        self._make_current()
        mujoco.mjr_uploadTexture(self._model, self._mjr_context, int(tex_id))

    def _camera(self, camera):
        """The ``MjvCamera`` of a camera id or name (-1: the free camera), made once per camera."""
        import mujoco

        if isinstance(camera, mujoco.MjvCamera):
            return camera
        cam = self._cameras.get(camera)
        if cam is None:
            m = self._model
            cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera) if isinstance(camera, str) else int(camera)
            if isinstance(camera, str) and cid == -1:
                raise ValueError(f'The camera "{camera}" does not exist.')
            if not -1 <= cid < m.ncam:
                raise ValueError(f"The camera id {cid} is out of range [-1, {m.ncam}).")
            cam = self._cameras[camera] = mujoco.MjvCamera()
            cam.fixedcamid = cid
            if cid == -1:
                cam.type = mujoco.mjtCamera.mjCAMERA_FREE
                mujoco.mjv_defaultFreeCamera(m, cam)
            else:
                cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        return cam

    def update_scene(self, data, camera=-1, scene_option=None) -> None:
        """``mujoco.Renderer.update_scene``: ``camera`` an id, a name or an ``MjvCamera``."""
        import mujoco

        opt = scene_option if scene_option is not None else mujoco.MjvOption()
        mujoco.mjv_updateScene(
            self._model, data, opt, None, self._camera(camera), mujoco.mjtCatBit.mjCAT_ALL.value, self._scene
        )

    def render(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB of the last ``update_scene``, as a view of a BGR image.

        The pixels are in a C-contiguous (H, W, 3) BGR array; the RGB result is its channel-reversed view, so
        ``rgb[:, :, ::-1]`` (what ``cv2.imencode`` wants) costs nothing, where a channel-reversed copy costs
        more than encoding the JPEG. ``np.ascontiguousarray(rgb)`` gives a plain RGB copy.
        """
        self.begin()
        return self.finish()

    def begin(self) -> None:
        """Start rendering the last ``update_scene``: the draw calls are issued and flushed, so Mesa's
        rasteriser threads draw the frame while the caller goes on (e.g. steps the physics); :meth:`finish`
        reads it back. ``begin(); finish()`` gives exactly :meth:`render`'s pixels."""
        import mujoco

        if self._mjr_context is None:
            raise RuntimeError("render cannot be called after close.")
        self._make_current()
        if self._synthetic_sky and self._sky_table is None:
            self._sky_table = self._measure_sky()
        mujoco.mjr_render(self._rect, self._scene, self._mjr_context)
        _gl_flush()
        self._begun = True

    def finish(self) -> np.ndarray:
        """The frame :meth:`begin` started, as :meth:`render` returns it (waits for the rasteriser)."""
        return self.finish_raw().develop()

    def finish_raw(self) -> RawFrame:
        """The frame :meth:`begin` started, read back but not developed: ``finish_raw().develop()`` is
        :meth:`finish`'s image. The read-back waits for the rasteriser; developing (sky, flip, channel order,
        about 1 ms of a 640x480 frame) can then run on another thread."""
        import mujoco

        if not self._begun:
            raise RuntimeError("LabelRenderer.finish() needs a begin() first.")
        self._begun = False
        self._make_current()
        sky = SkyView(self._sky_table, *self._view_rays(_SKY_GRID_PX)) if self._synthetic_sky else None
        ctx = self._mjr_context
        h, w = self._gl_rgb.shape[:2]
        if ctx.offSamples == 0:  # one BGRA read: the rasteriser's own layout, its alpha 0 where nothing was drawn
            from OpenGL import GL

            bgra = np.empty((h, w, 4), dtype=np.uint8)  # the frame's own: it may develop after the next read-back
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, ctx.offFBO)
            GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
            GL.glReadPixels(0, 0, w, h, GL.GL_BGRA, GL.GL_UNSIGNED_BYTE, bgra)
            return RawFrame(bgra, None, sky)
        gl_rgb = np.empty_like(self._gl_rgb)  # multisampled: mjr_readPixels resolves the samples first
        mujoco.mjr_readPixels(gl_rgb, self._depth, self._rect, ctx)  # bottom row first; depth: sky
        if not self._synthetic_sky:
            return RawFrame(gl_rgb)
        return RawFrame(gl_rgb, cv2.compare(self._depth, 0.0, cv2.CMP_LE), sky)

    # ------------------------------------------------------------------ synthesised sky

    def _view_rays(self, step: int) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], tuple[float, float, float]]:
        """The view rays of every ``step``-th pixel of the current frame, GL row order (bottom first): the ray
        grids of its frustum and the world z of the camera's forward, right and up vectors (:class:`SkyView`).

        The camera's forward, up and right vectors are orthonormal, so a ray ``n f + x r + y u`` through the
        near plane has the length ``sqrt(n^2 + x^2 + y^2)`` whatever the pose: three fixed grids per frustum,
        weighted by the world z components of ``f``, ``r`` and ``u``.
        """
        cam = self._scene.camera[0]
        key = (step, cam.frustum_center, cam.frustum_width, cam.frustum_bottom, cam.frustum_top, cam.frustum_near)
        if key not in self._ray_grids:
            h, w = self._gl_rgb.shape[:2]
            x = cam.frustum_center + cam.frustum_width * (2 * (np.arange(0, w, step) + step / 2) / w - 1)
            y = cam.frustum_bottom + (cam.frustum_top - cam.frustum_bottom) * (np.arange(0, h, step) + step / 2) / h
            xx, yy = np.meshgrid(x, y)
            norm = np.sqrt(cam.frustum_near**2 + xx**2 + yy**2)
            self._ray_grids[key] = (cam.frustum_near / norm, xx / norm, yy / norm)
        fwd, up = np.asarray(cam.forward, float), np.asarray(cam.up, float)
        right_z = fwd[0] * up[1] - fwd[1] * up[0]  # (forward x up)_z
        return self._ray_grids[key], (fwd[2], right_z, up[2])

    def _measure_sky(self) -> np.ndarray:
        """(bins, 3) uint8 skybox colour per sin(elevation) bin, from this frame rendered once with the skybox on."""
        import mujoco

        flags, rect, ctx = self._scene.flags, self._rect, self._mjr_context
        mujoco.mjr_render(rect, self._scene, ctx)
        mujoco.mjr_readPixels(self._gl_rgb, self._depth, rect, ctx)
        sky = self._depth <= 0.0
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = True
        try:
            mujoco.mjr_render(rect, self._scene, ctx)
            mujoco.mjr_readPixels(self._gl_rgb, None, rect, ctx)
        finally:
            flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
        if not sky.any():  # no sky in view: a neutral table (never used until the sky shows)
            return np.tile(self._gl_rgb.reshape(-1, 3).mean(axis=0), (_SKY_BINS, 1)).astype(np.uint8)
        b = _sky_bin(_sin_elevation(*self._view_rays(1))[sky])
        counts = np.bincount(b, minlength=_SKY_BINS)
        pixels = self._gl_rgb[sky].astype(float)
        sums = np.stack([np.bincount(b, pixels[:, c], minlength=_SKY_BINS) for c in range(3)], axis=1)
        seen = counts > 0
        table = np.empty((_SKY_BINS, 3))
        for c in range(3):  # bins the first frame did not see: the nearest seen elevation's colour
            table[:, c] = np.interp(np.arange(_SKY_BINS), np.flatnonzero(seen), sums[seen, c] / counts[seen])
        return np.clip(table + 0.5, 0, 255).astype(np.uint8)

    def close(self) -> None:
        """Free the GL resources (and the GL context, unless it was borrowed); safe to call twice."""
        ctx, self._mjr_context = self._mjr_context, None
        if ctx is not None:
            if self._gl_context is not None:
                self._gl_context.make_current()
            ctx.free()
        if self._owns_gl and self._gl_context is not None:
            self._gl_context.free()
        self._gl_context = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: the GL library may be gone already
            pass


def _gl_flush() -> None:
    """``glFlush`` on the current context: hands the queued draw calls to the rasteriser without waiting."""
    from OpenGL import GL  # PyOpenGL: a dependency of mujoco's Python bindings

    GL.glFlush()


def thread_gl_context(width: int = 640, height: int = 480):
    """This thread's offscreen GL context of ``width`` x ``height`` px, made on first use and kept for
    the thread's life, for :class:`LabelRenderer` to borrow (None where MuJoCo makes no context, as
    ``mujoco.Renderer``). A process that renders trial after trial (a grid worker) then compiles Mesa's shaders
    once; the pixels are the same as on a context of their own (tested). A GL context is current on one thread
    at a time, hence one per thread."""
    from mujoco import gl_context as gl

    if gl.GLContext is None:
        return None
    contexts = _THREAD_GL.__dict__.setdefault("contexts", {})
    key = (int(width), int(height))
    if key not in contexts:
        contexts[key] = gl.GLContext(*key)
    return contexts[key]


#: Per-thread offscreen GL contexts of :func:`thread_gl_context` (a cache of a resource: it changes no pixel).
_THREAD_GL = threading.local()


def make_renderer(model, width: int, height: int, *, share_gl_context: bool = True):
    """A :class:`LabelRenderer` for the label camera and its scene option, or a one-line :class:`RenderError`.

    The scene option shows geom group 2 only (marker board, post, ground visual); no shadows or reflections.
    ``share_gl_context``: draw on this thread's :func:`thread_gl_context` (False: a context of its own).
    """
    import mujoco

    backend = os.environ.get("MUJOCO_GL", "(unset)")
    try:
        ctx = thread_gl_context(width, height) if share_gl_context else None
        renderer = LabelRenderer(model, height, width, gl_context=ctx)
    except Exception as err:  # mujoco raises plain Exceptions from the GL layer
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise RenderError(
            f"No working OpenGL backend for offscreen rendering (MUJOCO_GL={backend}: {first}); "
            f"set MUJOCO_GL to one of {', '.join(GL_BACKENDS)} (egl works on CPU-only machines with Mesa)."
        ) from err
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = 0
    opt.geomgroup[2] = 1
    opt.sitegroup[:] = 0
    return renderer, opt
