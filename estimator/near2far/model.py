"""The near-to-far model: (elevation patch, speed) -> predicted instability in [0, 1], per patch or over a map.

Input. A ``P x P`` elevation patch (m; NaN = not sensed; row = y, column = x; :mod:`stability_nav.elevation`)
becomes five ``(P - 1) x (P - 1)`` channels (:func:`patch_channels`): the slopes to the next cell along x and along
y (``dz / resolution``, divided by ``slope_scale`` and clipped to +-``slope_clip``; 0 where either cell is
unknown), the two masks of those slopes, and the mask of sensed cells. Slopes see the shape of the ground, never
its absolute height, so a patch and the same patch lifted by a metre give the same prediction. The speed (m/s)
enters the head as ``v / 1.5`` and its square.

Network (:class:`Near2FarNet`): valid (unpadded) 3 x 3 convolutions with dilations 1, 1, 2, 2 and a last
convolution over what remains, ``channels`` wide with ELU, shrink the ``(P - 1)`` square to one cell; beside them
two patch statistics, ``log(1 + mean squared slope)`` along x and along y over the patch's sensed pairs (an
average pool, so a roughness measure the network need not learn); a 1 x 1 head (``hidden`` units, ELU, sigmoid)
adds the speed. Being fully convolutional, the same weights slide over a
whole map: :meth:`Near2FarModel.predict_grid` pads the elevation map by ``P // 2`` NaN cells, computes the
channels once and runs the trunk in row tiles, then the head once per speed level, with the same numbers as
:meth:`Near2FarModel.predict` on each cell's patch. A cell whose patch has fewer than ``min_known_fraction``
sensed cells is unknown (NaN), the rule the training pairs were kept by.

Checkpoint (:func:`save_near2far` / :func:`load_near2far`): a ``torch.save`` dict of plain types and tensors
(``torch.load(weights_only=True)``), read through :func:`stability_nav.estimator.checkpoint.read_payload`::

    {"format": "stability_nav.near2far.checkpoint", "schema_version": 1, "package_version": "0.1.0",
     "network": {"patch_cells": 17, "channels": 16, "hidden": 32},
     "input": {"resolution_m": 0.1, "slope_scale": float, "slope_clip": float, "min_known_fraction": 0.5,
               "speed_levels_mps": [0.5, 1.0, 1.5]},
     "state_dict": {name: tensor}, "training": {...}, "training_data": {...}, "metrics": {...}}

Its model card (:func:`render_card`) is made from those fields and written beside it by
``stability-nav near2far train`` (``<stem>.md``).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from stability_nav import __version__
from stability_nav.errors import ModelError
from stability_nav.estimator.checkpoint import plain_metadata, read_payload
from stability_nav.grid import Grid
from stability_nav.io.atomic import atomic_open
from stability_nav.limits import check_allocation

NEAR2FAR_FORMAT = "stability_nav.near2far.checkpoint"
NEAR2FAR_SCHEMA = 1

#: Speed the head's speed input is divided by (m/s): the robot's top speed.
SPEED_SCALE_MPS = 1.5

#: Channels of :func:`patch_channels`.
N_CHANNELS = 5

#: Patch statistics the head sees beside the convolutions: the log mean squared slope along x and along y.
N_STATS = 2

#: Layer name of speed level ``k`` in :meth:`Near2FarModel.predict_grid`'s grid.
LAYER = "instability_{k}"

#: Output rows per trunk tile of :meth:`Near2FarModel.predict_grid` (bounds its memory).
TILE_ROWS = 256

#: (kernel, dilation) of the trunk's convolutions before the last one; a layer that would shrink the map below one
#: cell is left out.
TRUNK = ((3, 1), (3, 1), (3, 2), (3, 2))


@dataclass(frozen=True)
class InputSpec:
    """What a model expects of its input and how it scales it.

    Attributes:
        resolution_m: Cell size of the elevation it was trained on (m); a map of another cell size is refused.
        slope_scale: Slopes are divided by this (their training spread) ...
        slope_clip: ... and clipped to +-this.
        min_known_fraction: Share of a patch that must be sensed for a prediction; else NaN.
        speed_levels_mps: Speed levels of the training drives (the default levels of a cost map).
    """

    resolution_m: float
    slope_scale: float = 0.1
    slope_clip: float = 10.0
    min_known_fraction: float = 0.5
    speed_levels_mps: tuple[float, ...] = (0.5, 1.0, 1.5)

    def __post_init__(self) -> None:
        for name in ("resolution_m", "slope_scale", "slope_clip"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ModelError(f"Near-to-far input {name} must be a finite number > 0, got {v!r}.")
        if not 0.0 <= self.min_known_fraction <= 1.0:
            raise ModelError(f"Near-to-far min_known_fraction must lie in [0, 1], got {self.min_known_fraction!r}.")
        object.__setattr__(self, "speed_levels_mps", tuple(float(s) for s in self.speed_levels_mps))


def patch_channels(elevation: torch.Tensor, spec: InputSpec) -> torch.Tensor:
    """``(B, 5, P - 1, Q - 1)`` model channels of ``(B, P, Q)`` elevation (m, NaN unknown); see the module docstring.

    The channel at ``[a, b]`` uses cells ``[a, b]``, ``[a, b + 1]`` and ``[a + 1, b]`` only, so channels of a map
    cut at a patch equal the patch's channels.
    """
    known = torch.isfinite(elevation)
    z = torch.where(known, elevation, torch.zeros((), dtype=elevation.dtype))
    base, right, up = z[:, :-1, :-1], z[:, :-1, 1:], z[:, 1:, :-1]
    k0 = known[:, :-1, :-1]
    kx, ky = k0 & known[:, :-1, 1:], k0 & known[:, 1:, :-1]
    scale = spec.resolution_m * spec.slope_scale
    gx = torch.where(kx, ((right - base) / scale).clamp(-spec.slope_clip, spec.slope_clip), 0.0)
    gy = torch.where(ky, ((up - base) / scale).clamp(-spec.slope_clip, spec.slope_clip), 0.0)
    return torch.stack([gx, gy, kx.to(z.dtype), ky.to(z.dtype), k0.to(z.dtype)], dim=1)


class Near2FarNet(nn.Module):
    """The fully convolutional network (see the module docstring).

    Args:
        patch_cells: Patch side ``P`` (cells), at least 3.
        channels: Width of the trunk.
        hidden: Width of the head.
    """

    def __init__(self, patch_cells: int = 17, channels: int = 16, hidden: int = 32) -> None:
        super().__init__()
        if patch_cells < 3:
            raise ModelError(f"Near2FarNet needs patches of at least 3 cells, got {patch_cells!r}.")
        self.patch_cells, self.channels, self.hidden = int(patch_cells), int(channels), int(hidden)
        size, c_in, layers = self.patch_cells - 1, N_CHANNELS, []
        for k, d in TRUNK:
            span = (k - 1) * d
            if size - span < 2:
                break
            layers += [nn.Conv2d(c_in, channels, k, dilation=d), nn.ELU()]
            c_in, size = channels, size - span
        layers += [nn.Conv2d(c_in, channels, size), nn.ELU()]
        self.convs = nn.Sequential(*layers)
        side = self.patch_cells - 1  # the patch mean as two passes of a separable box filter
        self.pool = nn.Sequential(nn.AvgPool2d((side, 1), stride=1), nn.AvgPool2d((1, side), stride=1))
        self.head = nn.Sequential(nn.Conv2d(channels + N_STATS + 2, hidden, 1), nn.ELU(), nn.Conv2d(hidden, 1, 1))

    def trunk(self, channels: torch.Tensor) -> torch.Tensor:
        """``(B, C + 2, h, w)`` features of patch channels ``(B, 5, h + P - 2, w + P - 2)``: the convolutions' and the
        log mean squared slope along x and along y over each patch's sensed pairs."""
        gx, gy, kx, ky = channels[:, 0:1], channels[:, 1:2], channels[:, 2:3], channels[:, 3:4]
        sx = self.pool(gx * gx) / (self.pool(kx) + 1e-6)
        sy = self.pool(gy * gy) / (self.pool(ky) + 1e-6)
        return torch.cat([self.convs(channels), torch.log1p(sx), torch.log1p(sy)], dim=1)

    def config(self) -> dict:
        return {"patch_cells": self.patch_cells, "channels": self.channels, "hidden": self.hidden}

    def start_at(self, value: float) -> None:
        """Set the output bias so that a zero head input predicts ``value`` (in (0, 1)): the labels' mean."""
        v = min(max(float(value), 1e-4), 1 - 1e-4)
        with torch.no_grad():
            self.head[-1].bias.fill_(math.log(v / (1 - v)))

    def head_on(self, features: torch.Tensor, speed_mps: torch.Tensor) -> torch.Tensor:
        """``(B, h, w)`` instability from trunk ``features`` (B, C, h, w) and speeds (B,) m/s."""
        s = (speed_mps.to(features.dtype) / SPEED_SCALE_MPS).reshape(-1, 1, 1, 1).expand(-1, 1, *features.shape[2:])
        return torch.sigmoid(self.head(torch.cat([features, s, s * s], dim=1)))[:, 0]

    def forward(self, channels: torch.Tensor, speed_mps: torch.Tensor) -> torch.Tensor:
        """``(B,)`` instability of ``(B, 5, P - 1, P - 1)`` patch channels at speeds ``(B,)`` m/s."""
        return self.head_on(self.trunk(channels), speed_mps)[:, 0, 0]


def known_fraction(known: np.ndarray, patch_cells: int) -> np.ndarray:
    """(H, W) share of sensed cells in each cell's ``P x P`` patch, from an (H, W) bool map (outside: unsensed)."""
    p, half = int(patch_cells), int(patch_cells) // 2
    padded = np.pad(known.astype(np.int64), ((half + 1, p - half), (half + 1, p - half)))
    c = padded.cumsum(axis=0).cumsum(axis=1)
    h, w = known.shape
    total = c[p : p + h, p : p + w] - c[:h, p : p + w] - c[p : p + h, :w] + c[:h, :w]
    return total / float(p * p)


@dataclass(eq=False)
class Near2FarModel:
    """A trained near-to-far model with its input contract.

    Attributes:
        net: The network (eval mode).
        spec: Input scaling, cell size, the unknown rule, the training speed levels.
        training: Training settings (JSON-ready), training_data: what it was trained on, metrics: its results.
    """

    net: Near2FarNet
    spec: InputSpec
    training: dict = field(default_factory=dict)
    training_data: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)

    @property
    def patch_cells(self) -> int:
        return self.net.patch_cells

    def unknown_prior(self) -> list[float] | None:
        """The instability to expect of ground of unknown kind at each speed level: the training pairs' mean label
        per level as the checkpoint records it (``training_data["label_level_means"]``); None where it records
        none for every level (a model trained before it was recorded)."""
        means = self.training_data.get("label_level_means") or []
        if len(means) != len(self.spec.speed_levels_mps) or any(m is None for m in means):
            return None
        return [float(m) for m in means]

    def predict(self, elevation: np.ndarray, speed_mps: np.ndarray, batch_size: int = 2048) -> np.ndarray:
        """(N,) instability in [0, 1] of (N, P, P) elevation patches (m, NaN unknown) at speeds (N,) m/s; NaN where
        less than ``min_known_fraction`` of the patch is sensed.

        Raises:
            ModelError: patches of another size, or speeds not one per patch.
        """
        e = np.asarray(elevation, np.float32)
        p = self.patch_cells
        if e.ndim != 3 or e.shape[1:] != (p, p):
            raise ModelError(f"Near-to-far patches must have shape (N, {p}, {p}), found {e.shape!r}.")
        v = np.broadcast_to(np.asarray(speed_mps, np.float32).reshape(-1), (len(e),)) if len(e) else np.zeros(0)
        out = np.full(len(e), np.nan, np.float32)
        ok = np.isfinite(e).mean(axis=(1, 2)) >= self.spec.min_known_fraction if len(e) else np.zeros(0, bool)
        idx = np.flatnonzero(ok)
        self.net.eval()
        with torch.inference_mode():
            for a in range(0, len(idx), batch_size):
                sel = idx[a : a + batch_size]
                x = patch_channels(torch.from_numpy(e[sel]), self.spec)
                out[sel] = self.net(x, torch.from_numpy(np.ascontiguousarray(v[sel]))).numpy()
        return out

    def predict_grid(self, elevation: Grid, speeds_mps=None, layer: str = "elevation") -> Grid:
        """Instability over a whole elevation map, one layer per speed level.

        Args:
            elevation: A grid with an ``elevation`` layer (m, NaN unknown; e.g.
                :meth:`~stability_nav.envs.range_sensor.ElevationMapper.grid`), at the model's cell size.
            speeds_mps: (K,) speed levels (m/s); None: the training levels (``spec.speed_levels_mps``).
            layer: The elevation layer's name.

        Returns:
            A grid of the same frame with layers ``instability_<k>`` (K of them, float32 in [0, 1], NaN where the
            cell's patch is under ``min_known_fraction`` sensed) and ``known_fraction``.

        Raises:
            ModelError: no such layer, another cell size, or bad speeds.
            ConfigError: a map whose prediction would not fit in the memory budget.
        """
        z, speeds = self._grid_input(elevation, speeds_mps, layer)
        h, w = z.shape
        p, half = self.patch_cells, self.patch_cells // 2
        padded = np.pad(z, ((half, p - 1 - half), (half, p - 1 - half)), constant_values=np.nan)
        frac = known_fraction(np.isfinite(z), p)
        out = np.full((len(speeds), h, w), np.nan, np.float32)
        v = torch.as_tensor(speeds, dtype=torch.float32)
        self.net.eval()
        with torch.inference_mode():
            for r0 in range(0, h, TILE_ROWS):
                r1 = min(h, r0 + TILE_ROWS)
                tile = torch.from_numpy(np.ascontiguousarray(padded[r0 : r1 + p - 1]))[None]
                feats = self.net.trunk(patch_channels(tile, self.spec))  # (1, C, r1 - r0, W)
                for k in range(len(speeds)):
                    out[k, r0:r1] = self.net.head_on(feats, v[k : k + 1])[0].numpy()
        out[:, frac < self.spec.min_known_fraction] = np.nan
        layers = {LAYER.format(k=k): out[k] for k in range(len(speeds))}
        layers["known_fraction"] = frac.astype(np.float32)
        return Grid(elevation.resolution_m, elevation.origin_m, layers, frame_id=elevation.frame_id)

    def _grid_input(self, elevation: Grid, speeds_mps, layer: str) -> tuple[np.ndarray, np.ndarray]:
        if layer not in elevation.layers:
            raise ModelError(f"The elevation map has no {layer!r} layer (it has {sorted(elevation.layers)}).")
        if not math.isclose(elevation.resolution_m, self.spec.resolution_m, rel_tol=1e-6):
            raise ModelError(
                f"The elevation map has {elevation.resolution_m:g} m cells but the model was trained on "
                f"{self.spec.resolution_m:g} m cells; map at {self.spec.resolution_m:g} m."
            )
        speeds = np.asarray(self.spec.speed_levels_mps if speeds_mps is None else speeds_mps, np.float64).reshape(-1)
        if speeds.size == 0 or not np.all(np.isfinite(speeds)) or np.any(speeds <= 0):
            raise ModelError(f"Speed levels must be finite and > 0 m/s, got {np.asarray(speeds_mps).tolist()!r}.")
        h, w = elevation.shape
        p = self.patch_cells
        tile = min(h, TILE_ROWS) + p
        check_allocation(
            f"Predicting a {h} x {w} cell map at {speeds.size} speeds",
            4 * h * w * (speeds.size + 4) + 4 * tile * (w + p) * (2 * self.net.channels + N_CHANNELS + 2),
            "predict a smaller elevation map",
        )
        return np.asarray(elevation.layers[layer], np.float32), speeds


# --------------------------------------------------------------------------------------------------------
# Checkpoint
# --------------------------------------------------------------------------------------------------------


def save_near2far(path: str | os.PathLike, model: Near2FarModel) -> Path:
    """Write the checkpoint of the module docstring atomically; returns its path."""
    path = Path(path)
    payload = {
        "format": NEAR2FAR_FORMAT,
        "schema_version": NEAR2FAR_SCHEMA,
        "package_version": __version__,
        "network": model.net.config(),
        "input": plain_metadata(dataclasses.asdict(model.spec)),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.net.state_dict().items()},
        "training": plain_metadata(model.training),
        "training_data": plain_metadata(model.training_data),
        "metrics": plain_metadata(model.metrics),
    }
    with atomic_open(path) as fh:
        torch.save(payload, fh)
    return path


def load_near2far(path: str | os.PathLike) -> Near2FarModel:
    """Read a near-to-far checkpoint.

    Raises:
        CheckpointNotFoundError: no such file.
        ModelError: not a near-to-far checkpoint (e.g. a stability estimator's), or weights that do not fit.
    """
    path = Path(path)
    raw = read_payload(path, NEAR2FAR_FORMAT, (NEAR2FAR_SCHEMA,), "`stability-nav near2far train`")
    try:
        net = Near2FarNet(**{k: int(v) for k, v in raw["network"].items()})
        spec = InputSpec(**raw["input"])
        net.load_state_dict(raw["state_dict"], strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ModelError(f"Near-to-far checkpoint {str(path)!r} is malformed ({first}); re-train it.") from err
    return Near2FarModel(
        net.eval(),
        spec,
        dict(raw.get("training") or {}),
        dict(raw.get("training_data") or {}),
        dict(raw.get("metrics") or {}),
    )
