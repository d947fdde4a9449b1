"""What the robot sees: a simulated range sensor (MuJoCo ray casts) and an elevation map built from its hits.

:class:`RangeSensor` casts a fixed fan of rays (``n_horizontal`` x ``n_vertical`` over the horizontal and
vertical fields of view) from a mount on the robot's ``base_link`` with :func:`mujoco.mj_multiRay`, against the
world as it is simulated. Each ray returns its first hit (so occlusion is natural), nothing beyond
``max_range_m``, and its range is perturbed by Gaussian noise (sd ``range_noise_m``) from a generator passed in.
Hits are points in the world (odometry) frame, (N, 3) m.

What the rays see, by geom group (see :mod:`stability_nav.envs.world`): groups 0 and 3 (the terrain
heightfield). The robot's own geoms (group 1, chassis and wheels) are left out by the group filter, and
``base_link`` is also passed as ``bodyexclude`` (it excludes only that body's own geoms, not the wheels of its
child bodies, hence the filter). Group 2 is left out too: it holds the visual-only ground plane at z = -0.02 m,
which would hide terrain below it (and with it the ArUco board, which the sensor therefore does not see).
Group 4 (the per-class contact copies of the same heightfield) is left out: it is the same surface.

:class:`ElevationMapper` accumulates hits into a :class:`stability_nav.grid.Grid` of fixed extent with layers
``elevation`` (the per-cell *mean* of hit z, m; NaN where never observed) and ``elevation_count`` (hits per
cell; 0 where never observed). The mean, not the max: the range noise is zero-mean, so on a surface the mean
converges to the surface height while the max is biased upward by about the noise's largest draw and grows
with the number of hits.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from stability_nav.errors import ConfigError
from stability_nav.grid import NAV2_NO_INFORMATION, Grid, write_map_server
from stability_nav.limits import check_allocation, check_range

#: Geom groups the rays may hit (1 = see, 0 = ignore), for mjvOption-style filtering: groups 0 and 3.
RAY_GEOM_GROUPS = np.array([1, 0, 0, 1, 0, 0], dtype=np.uint8)

#: Most rays one scan may cast.
MAX_RAYS = 2**20


@dataclass(frozen=True)
class RangeSensorConfig:
    """A range sensor's mount, field of view, ray pattern, range, noise and rate.

    Attributes:
        mount_x_m: Mount position along ``base_link`` x (forward, m).
        mount_height_m: Mount height above the ``base_link`` origin (m).
        pitch_deg: Downward pitch of the sensor's centre axis (deg; positive looks down).
        hfov_deg: Horizontal field of view (deg, (0, 360]), centred on the sensor's forward axis.
        vfov_deg: Vertical field of view (deg, [0, 180]), centred on the pitched axis.
        n_horizontal, n_vertical: Rays across ``hfov_deg`` and ``vfov_deg`` (>= 1 each).
        max_range_m: Largest range with a return (m); hits further away give no point.
        range_noise_m: Standard deviation of the Gaussian noise added to each range (m, >= 0).
        rate_hz: Scan rate (Hz), used by :meth:`RangeSensor.scan_if_due`.

    Raises:
        ConfigError: a value outside its range (e.g. a negative range, zero rays).
    """

    mount_x_m: float = 0.30
    mount_height_m: float = 0.25
    pitch_deg: float = 20.0
    hfov_deg: float = 90.0
    vfov_deg: float = 40.0
    n_horizontal: int = 64
    n_vertical: int = 16
    max_range_m: float = 6.0
    range_noise_m: float = 0.01
    rate_hz: float = 10.0

    def __post_init__(self) -> None:
        name = type(self).__name__
        check_range(f"{name}.mount_x_m", self.mount_x_m, -5.0, 5.0, "m")
        check_range(f"{name}.mount_height_m", self.mount_height_m, -5.0, 5.0, "m")
        check_range(f"{name}.pitch_deg", self.pitch_deg, -90.0, 90.0, "deg")
        check_range(f"{name}.hfov_deg", self.hfov_deg, 1e-3, 360.0, "deg")
        check_range(f"{name}.vfov_deg", self.vfov_deg, 0.0, 180.0, "deg")
        nh = check_range(f"{name}.n_horizontal", self.n_horizontal, 1, MAX_RAYS, integer=True)
        nv = check_range(f"{name}.n_vertical", self.n_vertical, 1, MAX_RAYS, integer=True)
        if nh * nv > MAX_RAYS:
            raise ConfigError(f"{name}: {nh} x {nv} rays is above the {MAX_RAYS} a scan may cast; use fewer.")
        check_range(f"{name}.max_range_m", self.max_range_m, 0.01, 1000.0, "m")
        check_range(f"{name}.range_noise_m", self.range_noise_m, 0.0, 10.0, "m")
        check_range(f"{name}.rate_hz", self.rate_hz, 1e-3, 1000.0, "Hz")

    @property
    def n_rays(self) -> int:
        """Rays per scan."""
        return int(self.n_horizontal) * int(self.n_vertical)

    def directions_body(self) -> np.ndarray:
        """(n_rays, 3) unit ray directions in the ``base_link`` frame (x forward, y left, z up).

        Rows run over elevation (outer, top to bottom) and azimuth (inner, left to right).
        """
        nh, nv = int(self.n_horizontal), int(self.n_vertical)
        full_turn = self.hfov_deg >= 360.0
        az = _spread(math.radians(self.hfov_deg), nh, endpoint=not full_turn)[::-1]  # left (+y) first
        el = _spread(math.radians(self.vfov_deg), nv, endpoint=True)[::-1]  # up first
        e, a = np.meshgrid(el, az, indexing="ij")
        d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)
        p = math.radians(self.pitch_deg)  # rotation about +y by +p pitches the forward axis down
        rot = np.array([[math.cos(p), 0.0, math.sin(p)], [0.0, 1.0, 0.0], [-math.sin(p), 0.0, math.cos(p)]])
        return d @ rot.T


def _spread(fov_rad: float, n: int, endpoint: bool) -> np.ndarray:
    """(n,) angles (rad) centred on 0 across ``fov_rad``; a single ray looks along 0."""
    if n == 1:
        return np.zeros(1)
    if endpoint:
        return np.linspace(-fov_rad / 2, fov_rad / 2, n)
    return -fov_rad / 2 + fov_rad * np.arange(n) / n


class RangeSensor:
    """A range sensor on a simulated robot, casting rays against the MuJoCo world.

    Args:
        model: The world's model (from :class:`stability_nav.envs.sim.RobotSim` or ``build_model``).
        config: Mount, field of view, rays, range, noise, rate.
        rng: Generator of the range noise (seeded by the caller; the same seed gives the same scans).
        body: Name of the body the sensor is mounted on (the robot's root body ``base_link``); its geoms are
            excluded (``bodyexclude``) besides the robot's geom group (see the module notes).

    Raises:
        ConfigError: ``body`` is not a body of ``model``.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        config: RangeSensorConfig | None = None,
        rng: np.random.Generator | None = None,
        body: str = "base_link",
    ) -> None:
        self.model = model
        self.config = config or RangeSensorConfig()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        try:
            self.body_id = int(model.body(body).id)
        except KeyError as err:
            raise ConfigError(f"RangeSensor: the model has no body {body!r} to mount the sensor on.") from err
        self._dirs_body = self.config.directions_body()
        self._mount = np.array([self.config.mount_x_m, 0.0, self.config.mount_height_m])
        n = self.config.n_rays
        self._geomid = np.zeros(n, dtype=np.int32)
        self._dist = np.zeros(n, dtype=np.float64)
        self._last_scan_s: float | None = None

    @property
    def period_s(self) -> float:
        """Time between scans (s)."""
        return 1.0 / self.config.rate_hz

    def pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """``(origin, directions)``: the sensor origin (3,) m and the (n_rays, 3) unit ray directions, world frame.

        Uses the body pose in ``data`` as last computed (``mj_forward`` / ``mj_step``).
        """
        pos = np.asarray(data.xpos[self.body_id], dtype=np.float64)
        rot = np.asarray(data.xmat[self.body_id], dtype=np.float64).reshape(3, 3)
        return pos + rot @ self._mount, self._dirs_body @ rot.T

    def ranges(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """True (noise-free) first-hit ranges of all rays: ``(origin (3,) m, dist (n_rays,) m)``; -1 = no hit."""
        origin, dirs = self.pose(data)
        mujoco.mj_multiRay(
            self.model,
            data,
            origin,
            np.ascontiguousarray(dirs).reshape(-1),
            RAY_GEOM_GROUPS,
            1,
            self.body_id,
            self._geomid,
            self._dist,
            None,
            self.config.n_rays,
            float(self.config.max_range_m),
        )
        return origin, self._dist.copy()

    def scan(self, data: mujoco.MjData) -> np.ndarray:
        """One scan: hit points (N, 3) m in the world frame, N <= n_rays (rays without a return are dropped).

        A ray returns its first hit if that lies within ``max_range_m`` (true range); its range then gets
        Gaussian noise of sd ``range_noise_m`` (one draw per ray of the scan, hit or not, so the noise stream
        does not depend on what was hit).
        """
        origin, dist = self.ranges(data)
        _, dirs = self.pose(data)
        noise = self.rng.normal(0.0, self.config.range_noise_m, size=dist.shape) if self.config.range_noise_m else 0.0
        hit = (dist >= 0.0) & (dist <= self.config.max_range_m)
        r = (dist + noise)[hit]
        return origin + r[:, None] * dirs[hit]

    def scan_if_due(self, data: mujoco.MjData, time_s: float) -> np.ndarray | None:
        """:meth:`scan` if at least one period has passed since the last scan (or none was taken), else None."""
        if self._last_scan_s is not None and time_s - self._last_scan_s < self.period_s - 1e-9:
            return None
        self._last_scan_s = float(time_s)
        return self.scan(data)


class ElevationMapper:
    """Accumulates range hits into an elevation grid of fixed extent.

    Args:
        origin_m: (x, y) of the corner of cell [0, 0] (m), world frame.
        size_m: (x, y) extent of the map (m); the grid has ``ceil(size / resolution)`` cells each way.
        resolution_m: Cell size (m, [0.01, 1]; 0.05 to 0.1 suits the robot).
        frame_id: Frame of the grid (default ``"odom"``).

    Raises:
        ConfigError: bad extent or resolution, or a grid above the memory budget.
    """

    def __init__(
        self,
        origin_m: tuple[float, float],
        size_m: tuple[float, float],
        resolution_m: float = 0.1,
        frame_id: str = "odom",
    ) -> None:
        res = check_range("ElevationMapper.resolution_m", resolution_m, 0.01, 1.0, "m")
        sx = check_range("ElevationMapper.size_m[0]", size_m[0], res, 1e5, "m")
        sy = check_range("ElevationMapper.size_m[1]", size_m[1], res, 1e5, "m")
        w, h = int(math.ceil(sx / res - 1e-9)), int(math.ceil(sy / res - 1e-9))
        # two float64 accumulators plus the two float32 layers of grid()
        check_allocation(
            f"A {h} x {w} elevation map ({sx:g} x {sy:g} m at {res:g} m cells)",
            float(h) * w * (8 + 8 + 4 + 4),
            "use a coarser resolution_m or a smaller size_m",
        )
        self._frame = Grid(res, origin_m, {"elevation_count": np.zeros((h, w), np.float32)}, frame_id=frame_id)
        self._sum = np.zeros(h * w, np.float64)
        self._count = np.zeros(h * w, np.float64)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) cells."""
        return self._frame.shape

    def clear(self) -> None:
        """Forget every hit (a new drive on the same extent)."""
        self._sum[:] = 0.0
        self._count[:] = 0.0

    def integrate(self, points: np.ndarray) -> int:
        """Add hits (N, 3) m, world frame; points outside the extent or not finite are ignored.

        Returns:
            The number of points that fell inside the map.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        p = p[np.all(np.isfinite(p), axis=1)]
        rows, cols, inside = self._frame.world_to_cell(p[:, 0], p[:, 1])
        flat = rows[inside] * self.shape[1] + cols[inside]
        # per touched cell, the scan's sum in hit order, then onto the map: no pass over the whole map per scan
        cells, inverse = np.unique(flat, return_inverse=True)
        self._sum[cells] += np.bincount(inverse, weights=p[inside, 2], minlength=cells.size)
        self._count[cells] += np.bincount(inverse, minlength=cells.size)
        return int(flat.size)

    def _cells(self, x, y, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(flat (N, K, K) cell indices, valid (N, K, K))`` of the cells at ``offsets`` (K,) around each point's."""
        res, (x0, y0) = self._frame.resolution_m, self._frame.origin_m
        h, w = self.shape
        fc = np.nan_to_num((np.asarray(x, np.float64).reshape(-1) - x0) / res, nan=-1e9)
        fr = np.nan_to_num((np.asarray(y, np.float64).reshape(-1) - y0) / res, nan=-1e9)
        cols = np.floor(np.clip(fc, -2.0 * w - 2, 2.0 * w + 2)).astype(np.int64)
        rows = np.floor(np.clip(fr, -2.0 * h - 2, 2.0 * h + 2)).astype(np.int64)
        rr = rows[:, None, None] + offsets[None, :, None]
        cc = cols[:, None, None] + offsets[None, None, :]
        valid = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        return np.where(valid, rr * w + cc, 0), valid

    def sample(self, x, y, cells: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """The elevation at points: the mean hit z of the sensed cell nearest each point within the
        ``cells x cells`` block of cells centred on the cell holding it (``cells`` odd; 1: that cell alone).

        A point's own cell wins when it is sensed; else the sensed cell of the block whose centre lies nearest the
        point (ties: the first in row-major order). No cells are averaged: the value is one cell's.

        Args:
            x, y: (N,) points (m, world frame).
            cells: Side of the block searched (cells, odd, >= 1).

        Returns:
            ``(elevation (N,) float64 m, NaN where no cell of the block is sensed or it lies outside the map;
            count (N,) float64 hits of the cell read, 0 there)``.

        Raises:
            ConfigError: ``cells`` is not an odd whole number >= 1.
        """
        k = int(check_range("ElevationMapper.sample cells", cells, 1, 255, integer=True))
        if k % 2 == 0:
            raise ConfigError(f"ElevationMapper.sample: cells must be odd (a block centred on a cell), got {cells!r}.")
        offs = np.arange(k) - k // 2
        flat, valid = self._cells(x, y, offs)
        count = np.where(valid, self._count[flat], 0.0).reshape(len(flat), -1)  # (N, K*K)
        res, (x0, y0) = self._frame.resolution_m, self._frame.origin_m
        fx = (np.asarray(x, np.float64).reshape(-1) - x0) / res  # the point in cell units
        fy = (np.asarray(y, np.float64).reshape(-1) - y0) / res
        dx = (np.floor(fx)[:, None] + offs[None, :] + 0.5) - fx[:, None]  # (N, K) to the block's cell centres
        dy = (np.floor(fy)[:, None] + offs[None, :] + 0.5) - fy[:, None]
        d2 = (dy[:, :, None] ** 2 + dx[:, None, :] ** 2).reshape(len(flat), -1)
        d2[:, (k * k) // 2] = -1.0  # the point's own cell first
        best = np.argmin(np.where(count > 0, d2, np.inf), axis=1)
        rows = np.arange(len(flat))
        n = count[rows, best]
        cell = flat.reshape(len(flat), -1)[rows, best]
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, self._sum[cell] / np.maximum(n, 1.0), np.nan), n

    def patches(self, x, y, patch_cells: int) -> np.ndarray:
        """(N, P, P) float32 elevation patches around points ``(x, y)`` (N,) m, NaN where unknown or outside the map.

        The same cells as :func:`stability_nav.grid.cut_patches` cuts from :meth:`grid`: patch ``[n, a, b]`` is
        cell ``[r_n + a - P // 2, c_n + b - P // 2]``, ``(r_n, c_n)`` the cell holding point ``n``; only the
        patches' cells are read, not the whole map.
        """
        p = int(check_range("ElevationMapper.patches patch_cells", patch_cells, 1, 255, integer=True))
        flat, valid = self._cells(x, y, np.arange(p) - p // 2)
        count = np.where(valid, self._count[flat], 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(count > 0, self._sum[flat] / count, np.nan).astype(np.float32)

    def grid(self) -> Grid:
        """The map as a :class:`Grid`: ``elevation`` (H, W) mean hit z (m; NaN where never observed) and
        ``elevation_count`` (H, W) hits per cell (0 where never observed)."""
        h, w = self.shape
        with np.errstate(invalid="ignore", divide="ignore"):
            elev = np.where(self._count > 0, self._sum / self._count, np.nan)
        return Grid(
            self._frame.resolution_m,
            self._frame.origin_m,
            {"elevation": elev.reshape(h, w), "elevation_count": self._count.reshape(h, w)},
            frame_id=self._frame.frame_id,
        )

    def save(self, path: str | os.PathLike) -> Path:
        """Write the map with :meth:`Grid.save` (npz); returns the path."""
        return self.grid().save(path)

    def export_nav2(self, yaml_path: str | os.PathLike, z_range_m: tuple[float, float]) -> tuple[Path, Path]:
        """Write the elevation as a Nav2 map_server image (PGM + YAML, ``mode: raw``) via ``write_map_server``.

        Pixel values are ``round(254 (z - lo) / (hi - lo))`` clipped to 0..254 for ``z_range_m = (lo, hi)`` (m),
        and 255 (no information) where never observed. It is an elevation image for viewing or a map server,
        not a cost map.

        Returns:
            ``(yaml_path, pgm_path)``.
        """
        lo, hi = (float(z) for z in z_range_m)
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            raise ConfigError(f"export_nav2: z_range_m must be two finite heights lo < hi (m), got {z_range_m!r}.")
        elev = self.grid().layers["elevation"].astype(np.float64)
        scaled = np.floor(0.5 + 254 * np.clip((np.nan_to_num(elev, nan=lo) - lo) / (hi - lo), 0, 1))
        img = np.where(np.isnan(elev), NAV2_NO_INFORMATION, scaled).astype(np.uint8)
        return write_map_server(yaml_path, img, self._frame.resolution_m, self._frame.origin_m, mode="raw")
