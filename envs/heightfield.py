"""Heightfield synthesis from a :class:`~stability_nav.terrain.TerrainSpec` and a seeded generator.

The surface is an isotropic Gaussian random field whose 1-D profile PSD along the driving direction follows
ISO 8608 (``G_d(n) = G_d(n0) (n/n0)^-w``) up to ``TerrainSpec.roughness_max_cpm`` (by default the standard's
fit range, wavelengths >= 0.35 m), plus half-ellipsoid rock bumps, half-ellipsoid pits for potholes and, for
jointed concrete, a height offset per slab (joint faulting). Synthesis shapes white noise in the
Fourier domain, then rescales so that the measured profile PSD (Welch, averaged over rows) matches the class
level over the band the field resolves. A circular pad around the start pose is kept free of rocks so each
trial starts level, as real trials start on a cleared spot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from stability_nav.limits import check_allocation
from stability_nav.terrain import ISO8608_N0, TerrainSpec


@dataclass(frozen=True)
class Heightfield:
    """A sampled terrain surface.

    Attributes:
        heights_m: (nrow, ncol) float32 heights (m); row index is y, column index is x.
        x0_m, y0_m: World coordinates of sample (0, 0) (m).
        cell_m: Sample spacing (m).
    """

    heights_m: np.ndarray
    x0_m: float
    y0_m: float
    cell_m: float

    @property
    def size_m(self) -> tuple[float, float]:
        """(length along x, width along y) in m."""
        nrow, ncol = self.heights_m.shape
        return ((ncol - 1) * self.cell_m, (nrow - 1) * self.cell_m)

    @property
    def center_m(self) -> tuple[float, float]:
        lx, ly = self.size_m
        return (self.x0_m + lx / 2, self.y0_m + ly / 2)

    def height_at(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Bilinear height (m) at world points; arrays of any matching shape."""
        from scipy.ndimage import map_coordinates

        cols = (np.asarray(x_m) - self.x0_m) / self.cell_m
        rows = (np.asarray(y_m) - self.y0_m) / self.cell_m
        return map_coordinates(self.heights_m, [rows, cols], order=1, mode="nearest")


def iso8608_profile_psd(n_cpm: np.ndarray, gd0_m3: float, waviness: float) -> np.ndarray:
    """ISO 8608 displacement PSD G_d(n) (m^3) at spatial frequencies ``n_cpm`` (cycles/m)."""
    return gd0_m3 * (np.asarray(n_cpm) / ISO8608_N0) ** (-waviness)


def profile_psd(heights_m: np.ndarray, cell_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean one-sided PSD of the rows (profiles along x): ``(n (cycles/m), G (m^3))`` via Welch."""
    nperseg = min(heights_m.shape[1], 256)
    n, g = signal.welch(heights_m, fs=1.0 / cell_m, nperseg=nperseg, axis=1, detrend="linear")
    return n, g.mean(axis=0)


def _random_field(
    shape: tuple[int, int], cell_m: float, waviness: float, max_cpm: float, rng: np.random.Generator
) -> np.ndarray:
    nrow, ncol = shape
    ky = np.fft.fftfreq(nrow, d=cell_m)
    kx = np.fft.rfftfreq(ncol, d=cell_m)
    k = np.hypot(ky[:, None], kx[None, :])
    k[0, 0] = np.inf
    # Isotropic 2-D PSD ~ k^-(w+1) gives 1-D profile PSD ~ n^-w; nothing above max_cpm.
    amp = np.where(k <= max_cpm, k ** (-(waviness + 1) / 2), 0.0)
    noise = rng.standard_normal((nrow, kx.size)) + 1j * rng.standard_normal((nrow, kx.size))
    return np.fft.irfft2(noise * amp, s=shape)


def _band(cell_m: float, ncol: int, max_cpm: float) -> tuple[float, float]:
    """Spatial frequencies (cycles/m) over which the profile PSD is matched to the class: from 4 cycles per field
    length to half the Nyquist frequency or half the roughness' upper limit (below it, the rows' PSD is the
    isotropic field's full one)."""
    length = ncol * cell_m
    return 4.0 / length, min(0.25 / cell_m, 0.5 * max_cpm)


def _scale_to_class(field: np.ndarray, spec: TerrainSpec) -> np.ndarray:
    if spec.roughness_gd0_m3 == 0:
        return np.zeros_like(field)
    n, g = profile_psd(field, spec.cell_size_m)
    lo, hi = _band(spec.cell_size_m, field.shape[1], spec.roughness_max_cpm)
    sel = (n >= lo) & (n <= hi)
    ratio = np.median(iso8608_profile_psd(n[sel], spec.roughness_gd0_m3, spec.waviness) / g[sel])
    return field * np.sqrt(ratio)


def _add_rocks(
    h: np.ndarray, xs: np.ndarray, ys: np.ndarray, spec: TerrainSpec, rng: np.random.Generator, keep_clear: tuple
) -> None:
    """Raise half-ellipsoid rocks (``spec.rocks``) on ``h`` in place, none within ``keep_clear`` (x, y, r)."""
    rocks = spec.rocks
    nrow, ncol = h.shape
    area = (nrow - 1) * (ncol - 1) * spec.cell_size_m**2
    count = rng.poisson(rocks.density_per_m2 * area)
    cx = xs[0] + rng.uniform(0, (ncol - 1) * spec.cell_size_m, count)
    cy = ys[0] + rng.uniform(0, (nrow - 1) * spec.cell_size_m, count)
    height = rng.uniform(*rocks.height_range_m, count)
    radius = rng.uniform(*rocks.radius_range_m, count)
    sx, sy, r_clear = keep_clear
    far = np.hypot(cx - sx, cy - sy) > r_clear + radius
    for x, y, hr, rr in zip(cx[far], cy[far], height[far], radius[far], strict=True):
        cells, bump = _dome(xs, ys, x, y, rr, hr)
        patch = h[cells]
        base = patch.mean() if patch.size else 0.0
        np.maximum(patch, base + bump, out=patch)


def _dome(xs: np.ndarray, ys: np.ndarray, x: float, y: float, radius: float, height: float) -> tuple:
    """The cells (row and column slices) under a half-ellipsoid of ``radius`` and ``height`` (m) centred at
    (x, y), and its height over each of them (m, 0 outside its footprint)."""
    c0, c1 = np.searchsorted(xs, [x - radius, x + radius])
    r0, r1 = np.searchsorted(ys, [y - radius, y + radius])
    dx = (xs[c0:c1] - x)[None, :]
    dy = (ys[r0:r1] - y)[:, None]
    return (slice(r0, r1), slice(c0, c1)), height * np.sqrt(np.clip(1.0 - (dx**2 + dy**2) / radius**2, 0.0, None))


def _add_potholes(
    h: np.ndarray, xs: np.ndarray, ys: np.ndarray, spec: TerrainSpec, rng: np.random.Generator, keep_clear: tuple
) -> None:
    """Cut half-ellipsoid pits (``spec.potholes``) into ``h`` in place, none within ``keep_clear`` (x, y, r)."""
    holes = spec.potholes
    area = (xs[-1] - xs[0]) * (ys[-1] - ys[0])
    count = rng.poisson(holes.density_per_m2 * area)
    cx = rng.uniform(xs[0], xs[-1], count)
    cy = rng.uniform(ys[0], ys[-1], count)
    depth = rng.uniform(*holes.depth_range_m, count)
    radius = rng.uniform(*holes.diameter_range_m, count) / 2
    sx, sy, r_clear = keep_clear
    far = np.hypot(cx - sx, cy - sy) > r_clear + radius
    ground = h.copy()  # each pit's depth counts from the surface before any pit, so overlaps are no deeper
    for x, y, dp, rr in zip(cx[far], cy[far], depth[far], radius[far], strict=True):
        cells, pit = _dome(xs, ys, x, y, rr, dp)
        patch = h[cells]
        base = ground[cells].mean() if patch.size else 0.0
        np.minimum(patch, base - pit, out=patch, where=pit > 0)


def _slab_offsets(xs: np.ndarray, ys: np.ndarray, spec: TerrainSpec, rng: np.random.Generator) -> np.ndarray:
    """(nrow, ncol) height offsets (m): one uniform draw in +-fault/2 per slab of a randomly placed square grid."""
    length, fault = spec.slabs.length_m, spec.slabs.fault_m
    phase = rng.uniform(0.0, length, 2)
    col = np.floor((xs - xs[0] + phase[0]) / length).astype(int)
    row = np.floor((ys - ys[0] + phase[1]) / length).astype(int)
    lift = rng.uniform(-fault / 2, fault / 2, (row[-1] + 1, col[-1] + 1))
    return lift[row[:, None], col[None, :]]


#: Peak bytes per heightfield cell during synthesis (complex FFT field, its spectrum and float copies).
HEIGHTFIELD_BYTES_PER_CELL = 80


def check_heightfield_size(
    x_range_m: tuple[float, float],
    y_range_m: tuple[float, float],
    cell_m: float,
    hint: str = "use a smaller field (e.g. a marker distance or arena size of at most 100 m)",
) -> tuple[int, int]:
    """``(rows, columns)`` of a heightfield over the ranges at ``cell_m``, refused first if it would not fit.

    Raises:
        ConfigError: The field would need more memory than ``stability_nav.limits.MEMORY_BUDGET_BYTES``.
    """
    ncol = int(np.ceil((x_range_m[1] - x_range_m[0]) / cell_m)) + 1
    nrow = int(np.ceil((y_range_m[1] - y_range_m[0]) / cell_m)) + 1
    check_allocation(
        f"A {nrow} x {ncol} heightfield ({x_range_m[1] - x_range_m[0]:g} x {y_range_m[1] - y_range_m[0]:g} m at "
        f"{cell_m:g} m cells)",
        HEIGHTFIELD_BYTES_PER_CELL * nrow * ncol,
        hint,
    )
    return nrow, ncol


def generate_heightfield(
    spec: TerrainSpec,
    rng: np.random.Generator,
    *,
    x_range_m: tuple[float, float],
    y_range_m: tuple[float, float],
    start_xy_m: tuple[float, float] = (0.0, 0.0),
    start_pad_m: float = 0.8,
) -> Heightfield:
    """Synthesise a heightfield covering ``x_range_m`` x ``y_range_m`` (world m).

    Args:
        spec: Terrain class.
        rng: Seeded generator; the same seed gives the same surface.
        x_range_m, y_range_m: Extent of the field (m).
        start_xy_m: Start position kept level and rock-free.
        start_pad_m: Radius of the level start pad (m).

    Returns:
        The heightfield, mean height 0 at the start pad.

    Raises:
        ConfigError: The field would need more memory than ``stability_nav.limits.MEMORY_BUDGET_BYTES``.
    """
    cell = spec.cell_size_m
    nrow, ncol = check_heightfield_size(x_range_m, y_range_m, cell)
    h = _scale_to_class(_random_field((nrow, ncol), cell, spec.waviness, spec.roughness_max_cpm, rng), spec)
    xs = x_range_m[0] + np.arange(ncol) * cell
    ys = y_range_m[0] + np.arange(nrow) * cell
    d = np.hypot(xs[None, :] - start_xy_m[0], ys[:, None] - start_xy_m[1])
    pad = np.clip((d - start_pad_m) / start_pad_m, 0.0, 1.0)  # 0 on the pad, ramps to 1 over one radius
    if spec.slabs.length_m > 0 and spec.slabs.fault_m > 0:
        h = h + _slab_offsets(xs, ys, spec, rng)
    h = h - h[d <= start_pad_m].mean() if np.any(d <= start_pad_m) else h
    h = h * pad
    if spec.rocks.density_per_m2 > 0:
        _add_rocks(h, xs, ys, spec, rng, (*start_xy_m, start_pad_m))
    if spec.potholes.density_per_m2 > 0:
        _add_potholes(h, xs, ys, spec, rng, (*start_xy_m, start_pad_m))
    return Heightfield(heights_m=h.astype(np.float32), x0_m=x_range_m[0], y0_m=y_range_m[0], cell_m=cell)
