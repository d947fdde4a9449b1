"""The input transform of a checkpoint and the module that applies it.

:class:`InputTransform` says what was done to raw windows before normalisation in training (zeroed channels,
the no-velocity ablation :data:`NO_VELOCITY`; a run-time clamp to the training range); :func:`input_module`
builds the network on raw windows with that transform and the normalisation inside
(:class:`~stability_nav.estimator.models.NormalizedModel`, or :class:`TransformedModel` when the transform is not
the identity). The checkpoint (:mod:`stability_nav.estimator.checkpoint`) stores the transform and the runtime
(:mod:`stability_nav.estimator.runtime`) applies it; both import it from here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from stability_nav.errors import ModelError
from stability_nav.estimator.models import NormalizedModel
from stability_nav.spec import WINDOW_SPEC, WindowSpec

#: The velocity channels of a window (zeroed by the no-velocity ablation).
VELOCITY_CHANNEL_NAMES: tuple[str, ...] = ("vx", "vy")


@dataclass(frozen=True)
class InputTransform:
    """What a model's training windows were made of, applied to raw windows before normalisation.

    Attributes:
        zero_channels: Names of channels set to 0 before normalisation (the no-velocity ablation:
            ``("vx", "vy")``); empty for none.
        velocity_source: How the training windows' vx, vy were measured (``"gps"``, ``"odom"``, ``"wheel"``
            of :data:`stability_nav.estimator.labels.windows.VELOCITY_SOURCES`), or None when unknown or
            zeroed. Informational: feed velocities measured the same way.
        clip_low: (C,) per-channel lower bounds (input units) that windows are clamped to after zeroing, or
            empty for no clamp; with ``clip_high``, the robust range of the training windows
            (:func:`~stability_nav.estimator.train.input_range`), so the network is not asked to extrapolate
            far beyond the IMU amplitudes it was trained on (e.g. rock impacts after training on grass and
            dirt). A run-time guard: the training windows themselves are not clamped.
        clip_high: (C,) per-channel upper bounds (input units), empty with ``clip_low``.
    """

    zero_channels: tuple[str, ...] = ()
    velocity_source: str | None = None
    clip_low: tuple[float, ...] = ()
    clip_high: tuple[float, ...] = ()

    @property
    def is_identity(self) -> bool:
        """True when windows go to the normalisation unchanged."""
        return not self.zero_channels and not self.clips

    @property
    def clips(self) -> bool:
        """True when windows are clamped to per-channel bounds."""
        return bool(self.clip_low) or bool(self.clip_high)

    def clip_bounds(self, spec: WindowSpec = WINDOW_SPEC) -> tuple[np.ndarray, np.ndarray]:
        """(C,) float32 lower and upper bounds (``-inf`` / ``inf`` without a clamp).

        Raises:
            ModelError: Bounds of the wrong length, not finite, or low > high.
        """
        n = spec.n_channels
        if not self.clips:
            return np.full(n, -np.inf, np.float32), np.full(n, np.inf, np.float32)
        low, high = np.asarray(self.clip_low, np.float32), np.asarray(self.clip_high, np.float32)
        if low.shape != (n,) or high.shape != (n,):
            raise ModelError(
                f"Input clamp bounds have {low.size} and {high.size} values for a window spec of {n} channels "
                f"({list(spec.channels)}); the checkpoint is inconsistent, re-train it."
            )
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(low <= high)):
            raise ModelError(
                f"Input clamp bounds low {low.tolist()!r} / high {high.tolist()!r} must be finite with low <= high; "
                "the checkpoint is inconsistent, re-train it."
            )
        return low, high

    def keep_mask(self, spec: WindowSpec = WINDOW_SPEC) -> np.ndarray:
        """(C,) float32: 1 for channels passed through, 0 for zeroed ones.

        Raises:
            ModelError: A zeroed channel is not in ``spec``.
        """
        unknown = [c for c in self.zero_channels if c not in spec.channels]
        if unknown:
            raise ModelError(
                f"Input transform zeroes channels {unknown!r} that the window spec lacks "
                f"({list(spec.channels)}); the checkpoint is inconsistent, re-train it."
            )
        return np.array([0.0 if c in self.zero_channels else 1.0 for c in spec.channels], np.float32)

    def apply(self, windows: np.ndarray, spec: WindowSpec = WINDOW_SPEC) -> np.ndarray:
        """A transformed copy of (N, C, L) raw windows (zeroed channels set to 0, then clamped)."""
        out = np.array(windows, copy=True)
        out[:, self.keep_mask(spec) == 0, :] = 0.0
        if self.clips:
            low, high = self.clip_bounds(spec)
            np.clip(out, low[None, :, None], high[None, :, None], out=out)
        return out

    def to_dict(self) -> dict:
        clip = {k: [float(v) for v in getattr(self, k)] if self.clips else None for k in ("clip_low", "clip_high")}
        return {"zero_channels": list(self.zero_channels), "velocity_source": self.velocity_source} | clip

    @classmethod
    def from_dict(cls, raw: dict | None) -> InputTransform:
        """Read :meth:`to_dict` output; None (a schema-1 checkpoint) is the identity transform."""
        if raw is None:
            return cls()
        source = raw.get("velocity_source")
        low, high = raw.get("clip_low"), raw.get("clip_high")  # absent before schema 4
        return cls(
            tuple(str(c) for c in raw["zero_channels"]),
            None if source is None else str(source),
            () if low is None else tuple(float(v) for v in low),
            () if high is None else tuple(float(v) for v in high),
        )


#: The no-velocity ablation: vx, vy zeroed.
NO_VELOCITY = InputTransform(zero_channels=VELOCITY_CHANNEL_NAMES)


class TransformedModel(NormalizedModel):
    """``model((clamp(x * keep, low, high) - mean) / std)``: a checkpoint's input transform and normalisation in
    the graph.

    Args:
        model: Network on normalised windows.
        mean: (C,) per-channel mean in input units.
        std: (C,) per-channel std (> 0) in input units.
        keep: (C,) 1 for channels passed through, 0 for channels the model was trained with zeroed.
        low: (C,) per-channel lower clamp bound in input units (None: ``-inf``, no clamp).
        high: (C,) per-channel upper clamp bound in input units (None: ``inf``).
    """

    def __init__(
        self,
        model: nn.Module,
        mean: np.ndarray,
        std: np.ndarray,
        keep: np.ndarray,
        low: np.ndarray | None = None,
        high: np.ndarray | None = None,
    ) -> None:
        super().__init__(model, mean, std)
        n = len(np.asarray(keep))
        self.clips = low is not None or high is not None
        low = np.full(n, -np.inf) if low is None else low
        high = np.full(n, np.inf) if high is None else high
        for name, vec in (("keep", keep), ("low", low), ("high", high)):
            self.register_buffer(name, torch.as_tensor(np.asarray(vec, np.float32)).reshape(1, -1, 1).clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C, L)`` raw windows -> ``(B, n_outputs)``."""
        x = x * self.keep
        if self.clips:
            x = torch.minimum(torch.maximum(x, self.low), self.high)
        return self.model((x - self.mean) / self.std)


def input_module(
    model: nn.Module, mean: np.ndarray, std: np.ndarray, transform: InputTransform, spec: WindowSpec = WINDOW_SPEC
) -> NormalizedModel:
    """The module on raw windows: a :class:`NormalizedModel`, or a :class:`TransformedModel` when needed."""
    if transform.is_identity:
        return NormalizedModel(model, mean, std).eval()
    low, high = transform.clip_bounds(spec) if transform.clips else (None, None)
    return TransformedModel(model, mean, std, transform.keep_mask(spec), low, high).eval()
