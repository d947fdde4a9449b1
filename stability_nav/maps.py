"""Terrain maps: a terrain class per cell, start and goal; shared by the RL environment and the planner.

A :class:`TerrainMap` says *what* ground is where; ``stability_nav.envs`` realises it as MuJoCo heightfields and
``stability_nav.planners`` turns it into a stability cost map. Cells follow the grid layout of
:mod:`stability_nav.grid`: ``classes[i, j]`` (row = y index, column = x index) covers
``x in [x0 + j r, x0 + (j + 1) r)``, ``y in [y0 + i r, y0 + (i + 1) r)`` with ``(x0, y0) = origin_m``.

npz file (:meth:`TerrainMap.save` / :meth:`TerrainMap.load`):

=================  ==========================================================================================
key                content
=================  ==========================================================================================
``format``         ``"stability_nav.terrain_map/1"``
``classes``        (H, W) int16, index into ``class_names``
``class_names``    (K,) str, terrain class names
``terrain_specs``  JSON list of the K :class:`~stability_nav.terrain.TerrainSpec` dicts (user terrains travel
                   with the map)
``resolution``     cell size (m)
``origin``         (2,) x, y of the corner of cell [0, 0] (m)
``start``          (3,) x (m), y (m), yaw (rad)
``goal``           (3,) x (m), y (m), yaw (rad)
``frame_id``       TF frame (str)
``seed``           generator seed, -1 if none
=================  ==========================================================================================

:func:`generate_terrain_map` draws seeded arenas whose straight start-goal line crosses rough ground
(``dirt_rocks`` with a ``dirt`` rim) while a smoother detour (``grass``, with ``pavement`` paving) goes around it,
so speed and route trade against instability.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from stability_nav.errors import ConfigError
from stability_nav.grid import Grid, check_frame, world_to_cell
from stability_nav.io.atomic import atomic_open, atomic_path
from stability_nav.io.npz import Field, Schema, load_npz
from stability_nav.limits import check_allocation, check_seed
from stability_nav.terrain import TerrainSpec, load_terrain

MAP_FORMAT = "stability_nav.terrain_map/1"

#: The members of a terrain map file (:meth:`TerrainMap.save`).
MAP_SCHEMA: Schema = {
    "format": Field("text", "scalar"),
    "classes": Field("integer", (None, None)),
    "class_names": Field("text", (None,)),
    "terrain_specs": Field("text", "scalar", required=False),
    "resolution": Field("number", "scalar"),
    "origin": Field("number", (2,)),
    "start": Field("number", (None,)),
    "goal": Field("number", (None,)),
    "frame_id": Field("text", "scalar", required=False),
    "seed": Field("integer", "scalar", required=False),
}

#: Picture colours of the built-in classes (RGB in [0, 1]); other classes take colours from ``_EXTRA_COLOURS``.
CLASS_COLOURS: dict[str, tuple[float, float, float]] = {
    "pavement": (0.62, 0.62, 0.65),
    "grass": (0.36, 0.65, 0.30),
    "dirt": (0.66, 0.49, 0.30),
    "dirt_rocks": (0.40, 0.27, 0.17),
}
_EXTRA_COLOURS = [(0.85, 0.75, 0.35), (0.35, 0.55, 0.80), (0.75, 0.40, 0.55), (0.45, 0.75, 0.75)]

Pose = tuple[float, float, float]
TerrainLike = str | os.PathLike | TerrainSpec


def resolve_terrains(terrains) -> tuple[TerrainSpec, ...]:
    """Terrain specs from names of built-in classes, terrain spec files or :class:`TerrainSpec` objects.

    Raises:
        ConfigError: unknown class name or bad file (the message lists the valid classes), duplicate names.
    """
    specs = tuple(t if isinstance(t, TerrainSpec) else load_terrain(t) for t in terrains)
    names = [s.name for s in specs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"Terrain map lists terrain classes {dup} more than once; give each class once.")
    if not specs:
        raise ConfigError("Terrain map needs at least one terrain class.")
    return specs


def _pose(value, what: str) -> Pose:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape == (2,):
        arr = np.append(arr, 0.0)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"Terrain map {what} must be (x, y[, yaw]) finite numbers (m, m, rad), got {value!r}.")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True, eq=False)
class TerrainMap:
    """A terrain class per cell, with start and goal poses.

    Attributes:
        classes: (H, W) int array of indices into ``terrains``; row = y index, column = x index.
        terrains: The K terrain classes (built-in names, spec files or specs are resolved on construction).
        resolution_m: Cell size (m).
        start: Start pose (x m, y m, yaw rad); (x, y) is accepted with yaw 0.
        goal: Goal pose (x m, y m, yaw rad).
        origin_m: (x, y) of the corner of cell [0, 0] (m).
        frame_id: TF frame of the map.
        seed: Seed of the generator that drew the map (None if not generated).
    """

    classes: np.ndarray
    terrains: tuple[TerrainSpec, ...]
    resolution_m: float
    start: Pose
    goal: Pose
    origin_m: tuple[float, float] = (0.0, 0.0)
    frame_id: str = "map"
    seed: int | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        res, org = check_frame(self.resolution_m, self.origin_m, "Terrain map")
        set_(self, "resolution_m", res)
        set_(self, "origin_m", org)
        set_(self, "terrains", resolve_terrains(self.terrains))
        cls = np.asarray(self.classes)
        if cls.ndim != 2 or 0 in cls.shape:
            raise ConfigError(f"Terrain map classes must be a non-empty (H, W) array, got shape {cls.shape}.")
        if not np.issubdtype(cls.dtype, np.integer):
            raise ConfigError(f"Terrain map classes must be integer class indices, got dtype {cls.dtype}.")
        k = len(self.terrains)
        if cls.min() < 0 or cls.max() >= k:
            raise ConfigError(
                f"Terrain map classes hold index {int(cls.max()) if cls.max() >= k else int(cls.min())}, "
                f"outside 0..{k - 1} of the {k} terrain classes {list(self.class_names)}."
            )
        cls = cls.astype(np.int16)
        cls.setflags(write=False)
        set_(self, "classes", cls)
        for what in ("start", "goal"):
            pose = _pose(getattr(self, what), what)
            if not self.contains(pose[0], pose[1]):
                xmin, xmax, ymin, ymax = self.extent_m
                raise ConfigError(
                    f"Terrain map {what} ({pose[0]:.3f}, {pose[1]:.3f}) m lies outside the map "
                    f"x {xmin:.2f}..{xmax:.2f}, y {ymin:.2f}..{ymax:.2f} m."
                )
            set_(self, what, pose)

    @property
    def class_names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.terrains)

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` cells."""
        return self.classes.shape

    @property
    def size_m(self) -> tuple[float, float]:
        """Extent along x and y (m)."""
        return (self.shape[1] * self.resolution_m, self.shape[0] * self.resolution_m)

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` (m)."""
        (x0, y0), (sx, sy) = self.origin_m, self.size_m
        return (x0, x0 + sx, y0, y0 + sy)

    def contains(self, x: float, y: float) -> bool:
        xmin, xmax, ymin, ymax = self.extent_m
        return bool(xmin <= x < xmax and ymin <= y < ymax)

    def class_index(self, name: str) -> int:
        """Index of a class name in :attr:`terrains`."""
        if name not in self.class_names:
            raise ConfigError(f"Terrain map has no class {name!r}; it has {list(self.class_names)}.")
        return self.class_names.index(name)

    def class_at(self, x, y) -> np.ndarray:
        """Class indices under points (m); -1 outside the map."""
        rows, cols, inside = world_to_cell(x, y, self.resolution_m, self.origin_m, self.shape)
        return np.where(inside, self.classes[rows, cols], -1)

    def class_fractions(self) -> dict[str, float]:
        """Share of the cells per class."""
        counts = np.bincount(self.classes.ravel(), minlength=len(self.terrains))
        return {n: float(c) / self.classes.size for n, c in zip(self.class_names, counts, strict=True)}

    def to_grid(self) -> Grid:
        """The map as a :class:`~stability_nav.grid.Grid` with a ``terrain_class`` layer (float32 indices)."""
        return Grid(self.resolution_m, self.origin_m, {"terrain_class": self.classes}, frame_id=self.frame_id)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the documented npz file atomically; returns its path."""
        path = Path(path)
        with atomic_open(path) as fh:
            np.savez_compressed(
                fh,
                format=np.array(MAP_FORMAT),
                classes=self.classes,
                class_names=np.array(self.class_names, dtype=str),
                terrain_specs=np.array(json.dumps([t.to_dict() for t in self.terrains])),
                resolution=np.float64(self.resolution_m),
                origin=np.asarray(self.origin_m, dtype=np.float64),
                start=np.asarray(self.start, dtype=np.float64),
                goal=np.asarray(self.goal, dtype=np.float64),
                frame_id=np.array(self.frame_id),
                seed=np.int64(-1 if self.seed is None else self.seed),
            )
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> TerrainMap:
        """Read a file written by :meth:`save`.

        Raises:
            ConfigError: missing or foreign file, missing keys, unknown or malformed terrain classes.
        """
        data = load_npz(
            path,
            MAP_SCHEMA,
            "terrain map",
            fix="write it with TerrainMap.save or `stability-nav costmap build --random-map`",
            file_format=("format", MAP_FORMAT),
        )
        names = [str(n) for n in data["class_names"]]
        if "terrain_specs" in data:
            try:
                specs = [TerrainSpec.from_dict(d) for d in json.loads(str(data["terrain_specs"]))]
            except json.JSONDecodeError as err:
                raise ConfigError(f"Terrain map file {str(path)!r} has malformed terrain_specs: {err}.") from err
            if [s.name for s in specs] != names:
                raise ConfigError(f"Terrain map file {str(path)!r}: terrain_specs do not match class_names {names}.")
        else:
            specs = names  # resolved by name: unknown classes raise ConfigError
        seed = int(data["seed"]) if "seed" in data else -1
        return cls(
            classes=data["classes"],
            terrains=tuple(specs),
            resolution_m=float(data["resolution"]),
            origin_m=tuple(data["origin"]),
            start=tuple(data["start"]),
            goal=tuple(data["goal"]),
            frame_id=str(data.get("frame_id", "map")),
            seed=None if seed < 0 else seed,
        )

    def colours(self) -> np.ndarray:
        """(K, 3) RGB colour per class, for pictures."""
        extra = iter(_EXTRA_COLOURS * (1 + len(self.terrains)))
        return np.array([CLASS_COLOURS.get(n) or next(extra) for n in self.class_names])

    def save_png(self, path: str | os.PathLike, dpi: int = 120) -> Path:
        """Picture of the map (classes, start, goal, straight line) as a PNG; returns its path."""
        from matplotlib.figure import Figure
        from matplotlib.patches import Patch

        fig = Figure(figsize=(6.4, 5.6))
        ax = fig.add_subplot()
        ax.imshow(self.colours()[self.classes], origin="lower", extent=self.extent_m, interpolation="nearest")
        (sx, sy, _), (gx, gy, _) = self.start, self.goal
        ax.plot([sx, gx], [sy, gy], "w--", lw=1, label="straight line")
        ax.plot(sx, sy, "o", color="tab:blue", ms=8, mec="w", label="start")
        ax.plot(gx, gy, "*", color="tab:red", ms=12, mec="w", label="goal")
        handles = [Patch(color=c, label=n) for n, c in zip(self.class_names, self.colours(), strict=True)]
        ax.legend(handles=handles + ax.get_legend_handles_labels()[0], loc="upper left", fontsize=7, framealpha=0.8)
        ax.set(xlabel="x (m)", ylabel="y (m)", title=f"Terrain map (seed {self.seed})")
        path = Path(path)
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
        return path


def _interp_weights(pos: np.ndarray, step: float, m: int) -> np.ndarray:
    """(len(pos), m) linear-interpolation weights from nodes ``k * step`` (k = 0..m-1) to positions ``pos``."""
    f = np.clip(pos / step, 0, m - 1 - 1e-9)
    k = np.floor(f).astype(int)
    w = np.zeros((len(pos), m), dtype=np.float32)
    rows = np.arange(len(pos))
    w[rows, k] = 1 - (f - k)
    w[rows, k + 1] = f - k
    return w


def _smooth_noise(n: int, res: float, size_m: float, sigma_m: float, rng: np.random.Generator) -> np.ndarray:
    """(n, n) smooth noise of unit std with correlation length ``sigma_m``, at cell centres of size ``res``.

    Drawn on a coarse lattice (spacing sigma/3, independent of ``res``) and interpolated, so the same seed gives
    the same shapes at every resolution, and a 200 m map at 0.1 m takes a fraction of a second.
    """
    step = sigma_m / 3.0
    m = int(math.ceil(size_m / step)) + 1
    coarse = ndimage.gaussian_filter(rng.standard_normal((m, m)), 3.0, mode="wrap")
    coarse /= max(float(coarse.std()), 1e-9)
    w = _interp_weights((np.arange(n) + 0.5) * res, step, m)
    return w @ coarse.astype(np.float32) @ w.T


def _rng(seed: int | np.random.Generator | None) -> tuple[np.random.Generator, int | None]:
    if isinstance(seed, np.random.Generator):
        return seed, None
    if seed is not None:
        seed = check_seed("Terrain map seed", seed)
    return np.random.default_rng(seed), seed


@dataclass(frozen=True)
class _Layout:
    """Random geometry of a generated map (all lengths in m)."""

    start: tuple[float, float]
    goal: tuple[float, float]
    shift_m: float  # band centre along the line, from the midpoint
    half_width_m: float  # band half width along the line
    gap_side: int  # +1: detour on the left of the line (seen from the start), -1 on the right
    gap_offset_m: float  # band ends this far from the line, on the detour side
    rim_m: float  # dirt rim width
    detour_width_m: float  # paved strip width beside the band


def _draw_layout(rng: np.random.Generator, size_m: float, margin_m: float) -> _Layout:
    s = size_m
    start = (margin_m, rng.uniform(0.4, 0.6) * s)
    goal = (s - margin_m, rng.uniform(0.4, 0.6) * s)
    length = math.dist(start, goal)
    return _Layout(
        start=start,
        goal=goal,
        shift_m=rng.uniform(-0.08, 0.08) * length,
        half_width_m=rng.uniform(0.12, 0.18) * length,
        gap_side=int(rng.choice([-1, 1])),
        gap_offset_m=rng.uniform(0.22, 0.3) * s,
        rim_m=max(0.6, rng.uniform(0.04, 0.06) * s),
        detour_width_m=max(1.5, rng.uniform(0.06, 0.1) * s),
    )


#: Peak bytes per cell while :func:`generate_terrain_map` draws a map (coordinate, distance and noise fields).
MAP_BYTES_PER_CELL = 100


def check_map_size(size_m: float, resolution_m: float) -> int:
    """Cells a side of a generated map, refused first if drawing it would not fit in the memory budget.

    Raises:
        ConfigError: ``MAP_BYTES_PER_CELL * n**2`` above ``stability_nav.limits.MEMORY_BUDGET_BYTES``.
    """
    n = int(round(size_m / resolution_m))
    check_allocation(
        f"A {n} x {n} terrain map ({size_m:g} m at {resolution_m:g} m cells)",
        MAP_BYTES_PER_CELL * n * n,
        "use a smaller map side (--size, --map-size, map_size_m) or coarser cells (--resolution, map_resolution_m)",
    )
    return n


def generate_terrain_map(
    seed: int | np.random.Generator | None = 0,
    size_m: float = 30.0,
    resolution_m: float = 0.1,
    *,
    rough: tuple[TerrainLike, TerrainLike] = ("dirt_rocks", "dirt"),
    smooth: tuple[TerrainLike, TerrainLike] = ("grass", "pavement"),
    margin_m: float | None = None,
    frame_id: str = "map",
) -> TerrainMap:
    """Draw a square arena whose straight start-goal line crosses rough ground, with a smoother detour.

    Start and goal sit near the left and right edges (x = margin, x = size - margin; y drawn in the middle
    fifth), both facing the goal. A band of ``rough[0]`` (core) with a ``rough[1]`` rim crosses the line,
    perpendicular to it, from one map edge to a gap on the other side; the gap holds a ``smooth[1]`` strip
    (the detour) on ``smooth[0]`` background, and a few ``rough[1]`` blobs are scattered elsewhere. Borders are
    perturbed by smooth noise. The same seed gives the same map.

    Args:
        seed: Seed (an int in [0, 2**32 - 1], ``stability_nav.limits.SEED_MAX``), a numpy Generator, or None
            (fresh entropy).
        size_m: Side of the square (m), at least 10.
        resolution_m: Cell size (m).
        rough: (core, rim) classes: names, spec files or specs.
        smooth: (background, detour paving) classes.
        margin_m: Distance of start and goal from the left/right edges (default max(2, 0.07 size)).
        frame_id: TF frame recorded in the map.

    Raises:
        ConfigError: unknown terrain class, size below 10 m, bad resolution or seed, or a map that would need
            more memory than ``stability_nav.limits.MEMORY_BUDGET_BYTES`` (refused before it is drawn).
    """
    if not (math.isfinite(size_m) and size_m >= 10.0):
        raise ConfigError(f"Terrain map size_m must be at least 10 m, got {size_m!r}.")
    res, _ = check_frame(resolution_m, (0.0, 0.0), "Terrain map")
    if size_m / res > 20_000:
        raise ConfigError(
            f"Terrain map of {size_m} m at {res} m has over 20000 cells a side; use a coarser resolution."
        )
    n = check_map_size(size_m, res)
    rng, seed_int = _rng(seed)
    terrains = resolve_terrains([*smooth, *rough])
    background, paving, core, rim = range(4)
    margin = max(2.0, 0.07 * size_m) if margin_m is None else float(margin_m)
    lay = _draw_layout(rng, size_m, margin)
    centres = (np.arange(n) + 0.5) * res
    x, y = np.meshgrid(centres, centres)  # (n, n): rows = y
    (sx, sy), (gx, gy) = lay.start, lay.goal
    length = math.dist(lay.start, lay.goal)
    d = np.array([gx - sx, gy - sy]) / length
    mid = np.array([(sx + gx) / 2, (sy + gy) / 2]) + lay.shift_m * d
    along = (x - mid[0]) * d[0] + (y - mid[1]) * d[1]
    across = lay.gap_side * (-(x - mid[0]) * d[1] + (y - mid[1]) * d[0])  # > 0 toward the detour
    sigma_m = 0.04 * size_m
    n1, n2, n3 = (_smooth_noise(n, res, size_m, sigma_m, rng) for _ in range(3))
    amp = 0.03 * size_m
    a_eff = np.abs(along) + amp * n1
    b_eff = across + amp * n2
    classes = np.full((n, n), background, dtype=np.int16)
    blobs = _smooth_noise(n, res, size_m, 0.6 * sigma_m, rng) > 2.0
    blobs &= np.abs(along) > lay.half_width_m + 2 * lay.rim_m
    classes[blobs] = rim
    detour = (b_eff > lay.gap_offset_m + 0.3 * lay.rim_m) & (b_eff < lay.gap_offset_m + lay.detour_width_m)
    classes[detour & (np.abs(along) + 0.5 * amp * n3 < lay.half_width_m + lay.detour_width_m)] = paving
    band = (a_eff < lay.half_width_m) & (b_eff < lay.gap_offset_m)
    classes[band] = rim
    classes[band & (a_eff < lay.half_width_m - lay.rim_m) & (b_eff < lay.gap_offset_m - lay.rim_m)] = core
    clear = max(1.5, 0.05 * size_m)
    for px, py in (lay.start, lay.goal):
        classes[(x - px) ** 2 + (y - py) ** 2 < clear**2] = background
    yaw = math.atan2(gy - sy, gx - sx)
    return TerrainMap(
        classes=classes,
        terrains=terrains,
        resolution_m=res,
        origin_m=(0.0, 0.0),
        start=(sx, sy, yaw),
        goal=(gx, gy, yaw),
        frame_id=frame_id,
        seed=seed_int,
    )
