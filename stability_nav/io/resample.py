"""Resampling an IMU stream onto the uniform grid the window spec assumes.

Method (explicit, so a reviewer can judge what the estimator sees):

* Grid: ``t_k = t_0 + round(k * 1e9 / rate_hz)`` ns for ``k = 0 .. floor((t_end - t_0) * rate_hz / 1e9)``:
  it starts at the first sample and never passes the last one, so nothing is extrapolated.
* Gyro and accel: piecewise-linear interpolation (``scipy.interpolate.interp1d(kind="linear")``) per axis.
  Linear keeps every value within the range of its two neighbours (no overshoot) and is exact for a
  stream already on the grid. Upsampling (30 Hz -> 200 Hz) adds no information above the source's
  Nyquist rate; downsampling does not low-pass first, so use a source at or above ``rate_hz`` where possible.
* Orientation (when present): spherical linear interpolation (``scipy.spatial.transform.Slerp``).
* Gaps longer than :data:`GAP_FACTOR` median sample periods are interpolated across too, with a
  :class:`~stability_nav.io.validate.RecordingWarning` saying how many there were.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from stability_nav.errors import RecordingError
from stability_nav.io.validate import RecordingWarning
from stability_nav.limits import check_allocation, check_range, check_setting
from stability_nav.recording import ImuStream

#: A gap between samples longer than this many median periods is reported when resampling across it.
GAP_FACTOR = 5.0

#: Memory one output sample costs while resampling (grid, interpolated gyro+accel and orientation, float64,
#: with the interpolator's temporaries): the estimate :func:`resample_imu` checks against the budget.
BYTES_PER_SAMPLE = 8 * (1 + 2 * 6 + 2 * 4)


def uniform_grid(t0_ns: int, t1_ns: int, rate_hz: float) -> np.ndarray:
    """Uniform stamps from ``t0_ns`` up to at most ``t1_ns`` at ``rate_hz``.

    Returns:
        (M,) int64 stamps (ns), ``M = floor((t1 - t0) * rate_hz / 1e9) + 1``.
    """
    if rate_hz <= 0:
        raise RecordingError(f"Resampling rate must be positive, got {rate_hz!r} Hz")
    n = int(np.floor((t1_ns - t0_ns) * rate_hz / 1e9 + 1e-9)) + 1
    return t0_ns + np.rint(np.arange(n) * (1e9 / rate_hz)).astype(np.int64)


def resample_imu(imu: ImuStream, rate_hz: float, *, source: str = "IMU") -> ImuStream:
    """Interpolate ``imu`` onto a uniform ``rate_hz`` grid spanning it (see the module docstring).

    Args:
        imu: Validated stream (strictly increasing stamps, at least two samples).
        rate_hz: Target rate (Hz).
        source: Recording description for messages.

    Returns:
        A new stream whose stamps are exactly ``1e9 / rate_hz`` ns apart (rounded to whole ns).

    Raises:
        RecordingError: Fewer than two samples (nothing to interpolate between).
    """
    if len(imu.t_ns) < 2:
        raise RecordingError(f"{source}: cannot resample an IMU stream of {len(imu.t_ns)} sample(s)")
    rate = check_range("rate_hz", rate_hz, 0.0, math.inf, "Hz")  # real and finite first
    n_out = (int(imu.t_ns[-1]) - int(imu.t_ns[0])) * rate / 1e9 + 1
    check_allocation(
        f"{source}: resampling the IMU at {rate:g} Hz ({n_out:.3g} samples)",
        n_out * BYTES_PER_SAMPLE,
        "resample at the window rate (200 Hz for the estimator)",
    )
    check_setting("rate_hz", rate, "rate_hz")
    _warn_gaps(imu.t_ns, source)
    grid = uniform_grid(int(imu.t_ns[0]), int(imu.t_ns[-1]), rate_hz)
    t_src = (imu.t_ns - imu.t_ns[0]).astype(np.float64)
    t_dst = (grid - imu.t_ns[0]).astype(np.float64)
    from scipy.interpolate import interp1d  # scipy loads in ~0.3 s: only when resampling
    from scipy.spatial.transform import Rotation, Slerp

    both = np.hstack([imu.gyro, imu.accel])  # (N, 6): gyro 3 | accel 3
    vals = interp1d(t_src, both, kind="linear", axis=0, assume_sorted=True)(t_dst)
    orientation = None
    if imu.orientation is not None:
        slerp = Slerp(t_src, Rotation.from_quat(imu.orientation))
        orientation = slerp(t_dst).as_quat()
    return ImuStream(t_ns=grid, gyro=vals[:, :3], accel=vals[:, 3:], orientation=orientation)


def _warn_gaps(t_ns: np.ndarray, source: str) -> None:
    d = np.diff(t_ns)
    n_gaps = int((d > GAP_FACTOR * np.median(d)).sum())
    if n_gaps:
        warnings.warn(
            f"{source}: IMU has {n_gaps} gaps longer than {GAP_FACTOR:g} sample periods (longest "
            f"{d.max() / 1e6:.1f} ms); resampling interpolates linearly across them",
            RecordingWarning,
            stacklevel=3,
        )
