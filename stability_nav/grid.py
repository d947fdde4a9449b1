"""A 2-D grid of named float32 layers in a metric frame (grid_map style), with npz and Nav2 map_server I/O.

Layout (shared by :class:`Grid`, the terrain map and the stability cost map):

* ``layers[name]`` is an ``(H, W)`` float32 array; row ``i`` is the y index, column ``j`` the x index, so cell
  ``[i, j]`` covers ``x in [x0 + j r, x0 + (j + 1) r)``, ``y in [y0 + i r, y0 + (i + 1) r)`` with
  ``(x0, y0) = origin_m`` (the corner of cell ``[0, 0]``) and ``r = resolution_m``.
* NaN means "no information" (as in ANYbotics' grid_map).

npz file (``Grid.save`` / ``Grid.load``): ``format`` = ``"stability_nav.grid/1"``, ``resolution`` (m per cell),
``origin`` (2,) m, ``frame_id`` (str), ``layer_names`` (str array), and one ``layer_<name>`` (H, W) float32 array
per layer.

Nav2 map_server export (:func:`write_map_server`): an 8-bit binary PGM (row 0 = the *top*, largest y, as images
are stored) plus the YAML that map_server reads (``image``, ``resolution``, ``origin`` = pose of the lower-left
pixel, ``negate``, ``occupied_thresh``, ``free_thresh``, ``mode``).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from stability_nav.errors import ConfigError
from stability_nav.io.atomic import atomic_open, atomic_path
from stability_nav.io.npz import Field, Schema, load_npz

GRID_FORMAT = "stability_nav.grid/1"
_LAYER_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_MAP_MODES = ("trinary", "scale", "raw")


def check_frame(resolution_m: float, origin_m, what: str = "Grid") -> tuple[float, tuple[float, float]]:
    """Validate a resolution (m, > 0, finite) and an origin ((x, y) in m, finite); return them as floats.

    Raises:
        ConfigError: naming the bad value.
    """
    try:
        res = float(resolution_m)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{what}: resolution must be a number in metres, got {resolution_m!r}.") from err
    if not (math.isfinite(res) and res > 0):
        raise ConfigError(f"{what}: resolution must be a finite number > 0 (m per cell), got {resolution_m!r}.")
    org = np.asarray(origin_m, dtype=float).reshape(-1)
    if org.shape != (2,) or not np.all(np.isfinite(org)):
        raise ConfigError(f"{what}: origin must be 2 finite numbers (x, y) in m, got {origin_m!r}.")
    return res, (float(org[0]), float(org[1]))


@dataclass
class Grid:
    """Named float32 layers over a regular grid (NaN = unknown).

    Attributes:
        resolution_m: Cell size (m).
        origin_m: (x, y) of the corner of cell [0, 0] in ``frame_id`` (m).
        layers: Layer name -> (H, W) float32 array, row = y index, column = x index.
        frame_id: TF frame of the grid (default ``"map"``).
    """

    resolution_m: float
    origin_m: tuple[float, float]
    layers: dict[str, np.ndarray] = field(default_factory=dict)
    frame_id: str = "map"

    def __post_init__(self) -> None:
        self.resolution_m, self.origin_m = check_frame(self.resolution_m, self.origin_m)
        layers, self.layers = self.layers, {}
        for name, arr in layers.items():
            self.add_layer(name, arr)

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` cells; ``(0, 0)`` while the grid has no layer."""
        for arr in self.layers.values():
            return arr.shape
        return (0, 0)

    @property
    def size_m(self) -> tuple[float, float]:
        """Extent along x and y (m)."""
        h, w = self.shape
        return (w * self.resolution_m, h * self.resolution_m)

    def add_layer(self, name: str, values: np.ndarray) -> None:
        """Add or replace a layer (converted to float32; must match the grid's shape)."""
        if not isinstance(name, str) or not _LAYER_NAME.match(name):
            raise ConfigError(f"Grid layer name must be an identifier (letters, digits, _), got {name!r}.")
        arr = np.asarray(values, dtype=np.float32)
        if arr.ndim != 2 or 0 in arr.shape:
            raise ConfigError(f"Grid layer {name!r} must be a non-empty 2-D (H, W) array, got shape {arr.shape}.")
        others = [a.shape for n, a in self.layers.items() if n != name]
        if others and arr.shape != others[0]:
            raise ConfigError(f"Grid layer {name!r} has shape {arr.shape}, expected {others[0]} like the others.")
        self.layers[name] = arr

    def world_to_cell(self, x, y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell indices of points. Returns ``(rows, cols, inside)``; indices are clipped where ``inside`` is False."""
        return world_to_cell(x, y, self.resolution_m, self.origin_m, self.shape)

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """``(xs, ys)``: (W,) x and (H,) y of the cell centres (m)."""
        h, w = self.shape
        r, (x0, y0) = self.resolution_m, self.origin_m
        return x0 + (np.arange(w) + 0.5) * r, y0 + (np.arange(h) + 0.5) * r

    def save(self, path: str | os.PathLike) -> Path:
        """Write the documented npz file atomically; returns its path."""
        path = Path(path)
        arrays = {f"layer_{n}": a for n, a in self.layers.items()}
        with atomic_open(path) as fh:
            np.savez_compressed(
                fh,
                format=np.array(GRID_FORMAT),
                resolution=np.float64(self.resolution_m),
                origin=np.asarray(self.origin_m, dtype=np.float64),
                frame_id=np.array(self.frame_id),
                layer_names=np.array(list(self.layers), dtype=str),
                **arrays,
            )
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> Grid:
        """Read a file written by :meth:`save`.

        Raises:
            ConfigError: missing file, not a grid npz, or invalid contents.
        """
        data = load_npz(
            path,
            GRID_SCHEMA,
            "grid",
            fix="write it with Grid.save or `stability-nav label-path`",
            file_format=("format", GRID_FORMAT),
        )
        names = [str(n) for n in data["layer_names"]]
        absent = [n for n in names if f"layer_{n}" not in data]
        if absent:
            raise ConfigError(f"Grid file {str(path)!r} names layers {absent} but does not hold them.")
        return cls(
            resolution_m=float(data["resolution"]),
            origin_m=tuple(data["origin"]),
            layers={n: data[f"layer_{n}"] for n in names},
            frame_id=str(data.get("frame_id", "map")),
        )


def world_to_cell(x, y, resolution_m: float, origin_m, shape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell ``(rows, cols)`` holding points ``(x, y)`` (m) and a mask of the points inside the grid.

    Indices are clipped into the grid; use ``inside`` to tell real hits from clipped ones.
    """
    h, w = shape
    fc = (np.asarray(x, dtype=float) - origin_m[0]) / resolution_m
    fr = (np.asarray(y, dtype=float) - origin_m[1]) / resolution_m
    inside = (fc >= 0) & (fc < w) & (fr >= 0) & (fr < h)
    # floor, then into [0, n - 1]; NaN goes to 0 (fmax ignores it), +-inf to the last / first cell
    cols = np.minimum(np.fmax(np.floor(fc), 0.0), w - 1).astype(np.intp)
    rows = np.minimum(np.fmax(np.floor(fr), 0.0), h - 1).astype(np.intp)
    return rows, cols, inside


def cut_patches(grid: Grid, layers, x, y, patch_cells: int) -> np.ndarray:
    """(N, C, P, P) float32 patches of ``layers`` around points ``(x, y)`` (N,) m; NaN outside the grid.

    Patch ``[n, :, a, b]`` is grid cell ``[r_n + a - P // 2, c_n + b - P // 2]`` with ``(r_n, c_n)`` the cell
    holding point ``n`` (an odd ``P`` keeps that cell in the middle); points beyond the grid give NaN patches.

    Raises:
        ConfigError: a layer the grid lacks, no layer, or ``patch_cells < 1``.
    """
    layers = list(layers)
    missing = [n for n in layers if n not in grid.layers]
    if missing or not layers:
        raise ConfigError(f"Grid lacks layers {missing or layers}; it has {sorted(grid.layers)}.")
    if int(patch_cells) < 1:
        raise ConfigError(f"patch_cells must be >= 1, got {patch_cells!r}.")
    p, half = int(patch_cells), int(patch_cells) // 2
    stack = np.stack([grid.layers[n] for n in layers])  # (C, H, W)
    padded = np.pad(stack, ((0, 0), (half, p - half), (half, p - half)), constant_values=np.nan)
    r, (x0, y0) = grid.resolution_m, grid.origin_m
    cols = np.floor((np.asarray(x, np.float64).reshape(-1) - x0) / r).astype(np.int64)
    rows = np.floor((np.asarray(y, np.float64).reshape(-1) - y0) / r).astype(np.int64)
    h, w = grid.shape
    # Points beyond the padding get all-NaN patches: clip into the padded frame's NaN border.
    rows, cols = np.clip(rows, -half - 1, h + half), np.clip(cols, -half - 1, w + half)
    out = np.full((len(rows), len(layers), p, p), np.nan, np.float32)
    offs = np.arange(p) - half
    rr = rows[:, None] + offs[None, :] + half  # (N, P) in padded coordinates
    cc = cols[:, None] + offs[None, :] + half
    valid_r = (rr >= 0) & (rr < padded.shape[1])
    valid_c = (cc >= 0) & (cc < padded.shape[2])
    rr_c, cc_c = np.clip(rr, 0, padded.shape[1] - 1), np.clip(cc, 0, padded.shape[2] - 1)
    vals = padded[:, rr_c[:, :, None], cc_c[:, None, :]]  # (C, N, P, P)
    ok = valid_r[:, :, None] & valid_c[:, None, :]
    out[:] = np.where(ok[None], vals, np.nan).transpose(1, 0, 2, 3)
    return out


#: The members of a grid file (:meth:`Grid.save`).
GRID_SCHEMA: Schema = {
    "format": Field("text", "scalar"),
    "resolution": Field("number", "scalar"),
    "origin": Field("number", (2,)),
    "layer_names": Field("text", (None,)),
    "frame_id": Field("text", "scalar", required=False),
    "layer_*": Field("number", (None, None), required=False),
}


#: Nav2 costmap values (nav2_costmap_2d): 0 free, 1..252 graded, 253 inscribed, 254 lethal, 255 no information.
NAV2_GRADED_MIN, NAV2_GRADED_MAX, NAV2_LETHAL, NAV2_NO_INFORMATION = 1, 252, 254, 255


def nav2_cost_values(instability: np.ndarray, lethal: np.ndarray | None = None) -> np.ndarray:
    """Nav2 cost values of an instability layer: the one mapping used by cost maps and path-label grids.

    Args:
        instability: (H, W) instability r in [0, 1] (row = y index); NaN = never observed.
        lethal: Optional (H, W) bool mask of untraversable cells (254); it wins over NaN.

    Returns:
        (H, W) uint8: ``round_half_up(1 + 251 r)`` (1..252) where observed, 254 where lethal, 255 where NaN.
    """
    r = np.asarray(instability, dtype=np.float64)
    graded = np.floor(NAV2_GRADED_MIN + 0.5 + (NAV2_GRADED_MAX - NAV2_GRADED_MIN) * np.clip(np.nan_to_num(r), 0, 1))
    out = np.where(np.isnan(r), NAV2_NO_INFORMATION, graded).astype(np.uint8)
    if lethal is not None:
        out[np.asarray(lethal, dtype=bool)] = NAV2_LETHAL
    return out


def write_map_server(
    yaml_path: str | os.PathLike,
    image: np.ndarray,
    resolution_m: float,
    origin_m,
    *,
    mode: str = "raw",
    negate: int = 0,
    occupied_thresh: float = 0.65,
    free_thresh: float = 0.25,
) -> tuple[Path, Path]:
    """Write a map_server map: a binary PGM (beside the YAML, same stem) and its YAML.

    Args:
        yaml_path: Output ``.yaml`` path.
        image: (H, W) uint8 values, row = y index (row 0 at the smallest y, as every grid here); it is flipped
            so the PGM's first row is the top of the map, as map_server expects.
        resolution_m: Cell size (m).
        origin_m: (x, y) of the lower-left corner of cell [0, 0] (m); written as ``[x, y, 0.0]``.
        mode: map_server ``mode`` (``trinary``, ``scale`` or ``raw``: pixel value taken as is).
        negate, occupied_thresh, free_thresh: map_server fields (used by trinary/scale modes).

    Returns:
        ``(yaml_path, pgm_path)``.
    """
    res, org = check_frame(resolution_m, origin_m, "map_server export")
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ConfigError(f"map_server image must be a 2-D uint8 array, got {img.dtype} {img.shape}.")
    if mode not in _MAP_MODES:
        raise ConfigError(f"map_server mode must be one of {_MAP_MODES}, got {mode!r}.")
    yaml_path = Path(yaml_path)
    pgm_path = yaml_path.with_suffix(".pgm")
    h, w = img.shape
    with atomic_open(pgm_path) as fh:
        fh.write(f"P5\n{w} {h}\n255\n".encode("ascii"))
        fh.write(np.ascontiguousarray(img[::-1]).tobytes())
    meta = {
        "image": pgm_path.name,
        "mode": mode,
        "resolution": res,
        "origin": [org[0], org[1], 0.0],
        "negate": int(negate),
        "occupied_thresh": float(occupied_thresh),
        "free_thresh": float(free_thresh),
    }
    with atomic_path(yaml_path) as tmp:
        tmp.write_text(yaml.safe_dump(meta, sort_keys=False))
    return yaml_path, pgm_path


def read_map_server(yaml_path: str | os.PathLike) -> tuple[np.ndarray, dict]:
    """Read a map written by :func:`write_map_server` (binary PGM only).

    Returns:
        ``(image, meta)``: (H, W) uint8 with row = y index (row 0 at the smallest y), and the YAML fields.
    """
    yaml_path = Path(yaml_path)
    if not yaml_path.is_file():
        raise ConfigError(f"No map_server YAML at {str(yaml_path)!r}.")
    meta = yaml.safe_load(yaml_path.read_text())
    if not isinstance(meta, dict) or "image" not in meta:
        raise ConfigError(f"{str(yaml_path)!r} is not a map_server YAML (no 'image' key).")
    raw = (yaml_path.parent / meta["image"]).read_bytes()
    m = re.match(rb"P5\s+(\d+)\s+(\d+)\s+255\s", raw)
    if m is None:
        raise ConfigError(f"{meta['image']!r} is not an 8-bit binary PGM (P5, maxval 255).")
    w, h = int(m.group(1)), int(m.group(2))
    body = raw[m.end() : m.end() + w * h]
    if len(body) != w * h:
        raise ConfigError(f"{meta['image']!r} is truncated: {len(body)} of {w * h} pixels.")
    img = np.frombuffer(body, dtype=np.uint8).reshape(h, w)[::-1].copy()
    return img, meta
