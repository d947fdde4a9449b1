"""Training pairs of the near-to-far model: the elevation sensed ahead of a labelled position, its speed, its label.

:func:`pair_drive` takes one drive's path labels (the estimator slid along it,
:func:`stability_nav.estimator.path_labels.table.label_drive`: a window's position is its centre-time pose) and
the drive's range scans (:class:`~stability_nav.elevation.HitLog`), and pairs each labelled window with

* the elevation patch around its position (``patch_cells`` square, axis-aligned, cut in the drive's map frame by
  :func:`~stability_nav.elevation.patches_before`) from only the scans taken up to the **look-ahead instant**: the
  last pose-track instant, not after the window's centre, at which the robot was at least ``lookahead_m`` from
  that position. So the patch is what the robot had sensed before it got there, as a map ahead of a robot is;
* the window's speed (m/s) and its label (``instability``, the estimator's prediction).

Windows are left out (counted in ``meta["dropped"]``) without a pose, slower than ``min_speed_mps``, turning
faster than ``max_yaw_rate_radps`` (mean |yaw rate| over the window from the pose track: the cost map's
instability is that of driving over a cell, and the estimator reads a turn as instability the ground does not
explain), without a look-ahead instant, or with less than ``min_known_fraction`` of the patch sensed.

npz file (:meth:`Near2FarSamples.save` / :meth:`Near2FarSamples.load`):

================  ===========================================================================================
key               content
================  ===========================================================================================
``format``        ``"stability_nav.near2far.samples/1"``
``elevation``     (N, P, P) float32 mean sensed z (m) per cell, NaN where nothing was sensed; row = y, col = x
``speed``         (N,) window mean planar speed (m/s)
``label``         (N,) label in [0, 1]
``x``, ``y``      (N,) window centre position (m, map frame)
``t_ns``          (N,) window centre time (ns); ``cut_t_ns`` (N,) the look-ahead instant (ns)
``yaw_rate``      (N,) mean |yaw rate| of the window (rad/s)
``drive``         (N,) index of the drive in ``meta["drives"]``
``resolution``    cell size (m)
``meta``          JSON: ``pairing`` (the :class:`PairConfig`), ``drives`` (one dict per drive), ``dropped``
                  (windows left out per reason); optional ``speed_levels_mps`` (the drives' speed levels)
                  and ``label_source`` (how the labels were made)
================  ===========================================================================================

No input holds a terrain class: the patch comes from the sensor alone. ``meta["drives"]`` may describe the maps
(seed, classes) for evaluation against class-based references.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stability_nav.elevation import HitLog, patches_before
from stability_nav.errors import DatasetError
from stability_nav.io.atomic import atomic_open
from stability_nav.io.jsonio import to_jsonable
from stability_nav.io.npz import Field, Schema, load_npz
from stability_nav.limits import check_range, check_setting

SAMPLES_FORMAT = "stability_nav.near2far.samples/1"

#: The members of a samples file.
SAMPLES_SCHEMA: Schema = {
    "format": Field("text", "scalar"),
    "elevation": Field("number", (None, None, None)),
    "speed": Field("number", (None,)),
    "label": Field("number", (None,)),
    "x": Field("number", (None,)),
    "y": Field("number", (None,)),
    "t_ns": Field("integer", (None,)),
    "cut_t_ns": Field("integer", (None,)),
    "yaw_rate": Field("number", (None,)),
    "drive": Field("integer", (None,)),
    "resolution": Field("number", "scalar"),
    "meta": Field("text", "scalar"),
}

#: Per-sample arrays of :class:`Near2FarSamples`, besides ``elevation``.
COLUMNS: tuple[str, ...] = ("speed", "label", "x", "y", "t_ns", "cut_t_ns", "yaw_rate", "drive")

#: Why a window was left out (keys of ``meta["dropped"]``).
DROP_REASONS: tuple[str, ...] = ("no_pose", "slow", "turning", "no_lookahead", "unsensed")


@dataclass(frozen=True)
class PairConfig:
    """How labelled windows become training pairs (see the module docstring).

    Attributes:
        patch_cells: Patch side ``P`` in cells (odd keeps the position's cell in the middle; 17 at 0.1 m is
            1.7 m, about twice the robot's length).
        lookahead_m: The patch is cut from the scans up to the last instant the robot was this far away (m).
        min_speed_mps: Windows slower than this are left out (m/s).
        max_yaw_rate_radps: Windows turning faster than this on average are left out (rad/s).
        min_known_fraction: Windows whose patch has fewer sensed cells than this share are left out; the model
            keeps the value and calls such cells unknown (NaN) at prediction.
        label: Label column of the path labels (``instability``).
    """

    patch_cells: int = 17
    lookahead_m: float = 2.0
    min_speed_mps: float = 0.2
    max_yaw_rate_radps: float = 0.1
    min_known_fraction: float = 0.5
    label: str = "instability"

    def __post_init__(self) -> None:
        check_setting("PairConfig.patch_cells", self.patch_cells, "patch_cells")
        check_setting("PairConfig.lookahead_m", self.lookahead_m, "lookahead_m")
        check_range("PairConfig.min_speed_mps", self.min_speed_mps, 0.0, 10.0, "m/s")
        check_range("PairConfig.max_yaw_rate_radps", self.max_yaw_rate_radps, 0.0, 100.0, "rad/s")
        check_range("PairConfig.min_known_fraction", self.min_known_fraction, 0.0, 1.0)


@dataclass(eq=False)
class Near2FarSamples:
    """Training pairs (see the module docstring for the arrays).

    Attributes:
        elevation: (N, P, P) float32 patches, NaN = not sensed.
        columns: :data:`COLUMNS` -> (N,) arrays.
        resolution_m: Cell size of the patches (m).
        meta: ``pairing``, ``drives``, ``dropped`` (JSON-ready).
    """

    elevation: np.ndarray
    columns: dict[str, np.ndarray]
    resolution_m: float
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        e = np.asarray(self.elevation, np.float32)
        if e.ndim != 3 or e.shape[1] != e.shape[2] or e.shape[1] < 2:
            raise DatasetError(f"Near-to-far patches must be (N, P, P) with P >= 2, got shape {e.shape}.")
        self.elevation = e
        missing = [c for c in COLUMNS if c not in self.columns]
        if missing:
            raise DatasetError(f"Near-to-far samples lack columns {missing}.")
        bad = [c for c in COLUMNS if np.shape(self.columns[c]) != (len(e),)]
        if bad:
            raise DatasetError(f"Near-to-far columns {bad} do not hold one value per patch ({len(e)}).")
        label = np.asarray(self.columns["label"], np.float64)
        if np.any(~np.isfinite(label)) or np.any(label < 0) or np.any(label > 1):
            raise DatasetError("Near-to-far labels must be finite and lie in [0, 1].")

    def __len__(self) -> int:
        return len(self.elevation)

    @property
    def patch_cells(self) -> int:
        return int(self.elevation.shape[1])

    @property
    def speed(self) -> np.ndarray:
        return np.asarray(self.columns["speed"], np.float64)

    @property
    def label(self) -> np.ndarray:
        return np.asarray(self.columns["label"], np.float64)

    def subset(self, keep: np.ndarray) -> Near2FarSamples:
        """The samples where ``keep`` (bool (N,) or indices) selects them; same meta."""
        return Near2FarSamples(
            self.elevation[keep],
            {k: np.asarray(v)[keep] for k, v in self.columns.items()},
            self.resolution_m,
            self.meta,
        )

    def save(self, path: str | os.PathLike) -> Path:
        """Write the documented npz file atomically; returns its path."""
        path = Path(path)
        with atomic_open(path) as fh:
            np.savez_compressed(
                fh,
                format=np.array(SAMPLES_FORMAT),
                elevation=self.elevation,
                resolution=np.float64(self.resolution_m),
                meta=np.array(json.dumps(to_jsonable(self.meta))),
                **{k: np.asarray(v) for k, v in self.columns.items()},
            )
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> Near2FarSamples:
        """Read a file written by :meth:`save`.

        Raises:
            DatasetError: a missing, foreign or malformed file.
        """
        data = load_npz(
            path,
            SAMPLES_SCHEMA,
            "near-to-far samples",
            error=DatasetError,
            fix="write it with `stability-nav near2far collect`",
            file_format=("format", SAMPLES_FORMAT),
        )
        try:
            meta = json.loads(str(data["meta"]))
        except json.JSONDecodeError as err:
            raise DatasetError(f"Near-to-far samples {str(path)!r} have malformed meta JSON: {err}.") from err
        try:
            return cls(data["elevation"], {k: data[k] for k in COLUMNS}, float(data["resolution"]), meta)
        except DatasetError as err:
            raise DatasetError(f"Near-to-far samples {str(path)!r}: {err}") from err


def _filled_heading(heading: np.ndarray) -> np.ndarray:
    """The heading with NaN gaps filled by linear interpolation (unwrapped)."""
    h = np.asarray(heading, np.float64)
    ok = np.isfinite(h)
    if not ok.any():
        return np.zeros_like(h)
    idx = np.arange(len(h))
    return np.interp(idx, idx[ok], np.unwrap(h[ok]))


def window_yaw_rate(track, t_start_ns: np.ndarray, t_end_ns: np.ndarray) -> np.ndarray:
    """(N,) mean |yaw rate| (rad/s) of the pose-track samples within each window's span."""
    t = (np.asarray(track.t_ns, np.int64) - int(track.t_ns[0])) * 1e-9
    if len(t) < 2:
        return np.zeros(len(t_start_ns))
    rate = np.abs(np.gradient(_filled_heading(track.heading), t))
    c = np.concatenate([[0.0], np.cumsum(rate)])
    lo = np.searchsorted(track.t_ns, t_start_ns, side="left")
    hi = np.searchsorted(track.t_ns, t_end_ns, side="right")
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)


def lookahead_instants(track, xy: np.ndarray, t_ns: np.ndarray, distance_m: float, chunk: int = 256) -> np.ndarray:
    """(N,) int64 last pose-track instant at or before ``t_ns[i]`` with the robot ``distance_m`` or more from
    ``xy[i]``; -1 where there is none."""
    txy, tt = np.asarray(track.xy, np.float64), np.asarray(track.t_ns, np.int64)
    ok = np.isfinite(txy).all(axis=1)
    txy, tt = txy[ok], tt[ok]
    out = np.full(len(xy), -1, np.int64)
    for a in range(0, len(xy), chunk):
        p, t = xy[a : a + chunk], t_ns[a : a + chunk]
        far = np.hypot(txy[None, :, 0] - p[:, None, 0], txy[None, :, 1] - p[:, None, 1]) >= distance_m
        cand = far & (tt[None, :] <= t[:, None])  # (n, M)
        last = len(tt) - 1 - np.argmax(cand[:, ::-1], axis=1)
        out[a : a + chunk] = np.where(cand.any(axis=1), tt[last], -1)
    return out


def _window_stages(labels, cfg: PairConfig) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """``({reason: (N,) bool window passes}, (N,) mean |yaw rate|)`` of the rules that look at a window alone."""
    c = labels.columns
    if cfg.label not in c:
        raise DatasetError(f"Path labels have no {cfg.label!r} column; they hold {sorted(c)}.")
    xy = np.column_stack([c["x"], c["y"]]).astype(np.float64)
    yaw_rate = window_yaw_rate(labels.track, np.asarray(c["t_start_ns"]), np.asarray(c["t_end_ns"]))
    stages = {
        "no_pose": np.isfinite(xy).all(axis=1) & np.isfinite(np.asarray(c[cfg.label], np.float64)),
        "slow": np.asarray(c["speed"], np.float64) >= cfg.min_speed_mps,
        "turning": yaw_rate <= cfg.max_yaw_rate_radps,
    }
    return stages, yaw_rate


def straight_windows(labels, cfg: PairConfig | None = None):
    """The windows of a drive's path labels that the pairing's own rules keep: with a pose and a label, at least
    ``min_speed_mps`` and turning at most ``max_yaw_rate_radps`` (the look-ahead and sensing rules aside).

    For the observed layer of a cost map (``stability_nav.app.near2far.path_labels_costmap``): the cost of a cell
    is that of driving over it, and the estimator reads a turn or a turn on the spot as instability the ground does
    not explain.

    Args:
        labels: A drive's :class:`~stability_nav.estimator.path_labels.table.PathLabels`.
        cfg: The rules (default :class:`PairConfig`).

    Returns:
        The same labels with only those windows (the pose track unchanged).
    """
    stages, _ = _window_stages(labels, cfg or PairConfig())
    keep = np.logical_and.reduce(list(stages.values()))
    return dataclasses.replace(labels, columns={k: np.asarray(v)[keep] for k, v in labels.columns.items()})


def pair_drive(
    hits: HitLog, labels, frame, cfg: PairConfig | None = None, drive_meta: dict | None = None
) -> Near2FarSamples:
    """Pair one drive's labelled windows with the elevation sensed ahead of them (see the module docstring).

    Args:
        hits: The drive's range scans, stamped on the recording's clock.
        labels: The drive's :class:`~stability_nav.estimator.path_labels.table.PathLabels` (``columns`` with
            ``x, y, t_ns, t_start_ns, t_end_ns, speed`` and the label; ``track``), in the frame of ``hits``.
        frame: ``(resolution_m, origin_m, (H, W))`` of the cells (``stability_nav.elevation.frame_of(grid)`` of the
            drive's elevation map).
        cfg: Pairing settings.
        drive_meta: JSON-ready description of the drive (map, seed), stored as ``meta["drives"][0]``.

    Returns:
        The kept pairs (possibly none), all with ``drive == 0``.
    """
    cfg = cfg or PairConfig()
    c = labels.columns
    xy = np.column_stack([c["x"], c["y"]]).astype(np.float64)
    t_ns = np.asarray(c["t_ns"], np.int64)
    speed = np.asarray(c["speed"], np.float64)
    stages, yaw_rate = _window_stages(labels, cfg)
    cut = lookahead_instants(labels.track, np.where(stages["no_pose"][:, None], xy, 0.0), t_ns, cfg.lookahead_m)
    stages["no_lookahead"] = cut >= 0
    keep, dropped = np.ones(len(t_ns), bool), {}
    for reason, ok in stages.items():
        dropped[reason] = int((keep & ~ok).sum())
        keep &= ok
    elev, _ = patches_before(hits, frame, xy[keep], cut[keep], cfg.patch_cells)
    sensed = np.isfinite(elev).mean(axis=(1, 2)) >= cfg.min_known_fraction
    dropped["unsensed"] = int((~sensed).sum())
    idx = np.flatnonzero(keep)[sensed]
    columns = {
        "speed": speed[idx],
        "label": np.clip(np.asarray(c[cfg.label], np.float64)[idx], 0.0, 1.0),
        "x": xy[idx, 0],
        "y": xy[idx, 1],
        "t_ns": t_ns[idx],
        "cut_t_ns": cut[idx],
        "yaw_rate": yaw_rate[idx],
        "drive": np.zeros(len(idx), np.int64),
    }
    meta = {
        "pairing": dataclasses.asdict(cfg),
        "drives": [{**(drive_meta or {}), "windows": len(t_ns), "kept": len(idx), "dropped": dropped}],
        "dropped": dropped,
    }
    return Near2FarSamples(elev[sensed], columns, float(frame[0]), meta)


def concat_samples(parts: Sequence[Near2FarSamples]) -> Near2FarSamples:
    """Samples of several drives in one set: ``drive`` renumbered over the parts' ``meta["drives"]``.

    Raises:
        DatasetError: no part, or parts of different cell sizes, patch sizes or pairing settings.
    """
    parts = list(parts)
    if not parts:
        raise DatasetError("No near-to-far samples to join.")
    first = parts[0]
    for p in parts[1:]:
        if not math.isclose(p.resolution_m, first.resolution_m) or p.patch_cells != first.patch_cells:
            raise DatasetError(
                f"Near-to-far samples of {p.patch_cells} cells at {p.resolution_m:g} m cannot join samples of "
                f"{first.patch_cells} cells at {first.resolution_m:g} m; pair every drive with one PairConfig."
            )
        if p.meta.get("pairing") != first.meta.get("pairing"):
            raise DatasetError("Near-to-far samples paired with different settings cannot be joined.")
    drives, columns, offset = [], {k: [] for k in COLUMNS}, 0
    for p in parts:
        for k in COLUMNS:
            v = np.asarray(p.columns[k])
            columns[k].append(v + offset if k == "drive" else v)
        drives.extend(p.meta.get("drives", []))
        offset += len(p.meta.get("drives", [])) or 1
    dropped = {r: int(sum(p.meta.get("dropped", {}).get(r, 0) for p in parts)) for r in DROP_REASONS}
    meta = {"pairing": first.meta.get("pairing"), "drives": drives, "dropped": dropped}
    levels = sorted({float(v) for p in parts for v in p.meta.get("speed_levels_mps") or ()})
    if levels:
        meta["speed_levels_mps"] = levels
    sources = list(dict.fromkeys(str(p.meta["label_source"]) for p in parts if p.meta.get("label_source")))
    if sources:
        meta["label_source"] = "; ".join(sources)
    elevation = np.concatenate([p.elevation for p in parts])
    return Near2FarSamples(elevation, {k: np.concatenate(v) for k, v in columns.items()}, first.resolution_m, meta)
