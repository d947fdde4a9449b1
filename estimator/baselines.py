"""Baselines for the stability score, each fitted on training data only: ``fit(X, y)`` / ``predict(X)``.

All take raw windows ``X: (N, 8, 200)`` in WINDOW_SPEC order and units and return ``(N,)`` float32
scores; labels ``y: (N,)`` are C3 scores normalised to [0, 1].

* :class:`ConstantBaseline`: the training-set mean label.
* :class:`BandPowerBaseline`: Castro et al. 2023 ("How does it feel?"), unsupervised: band power of raw
  accel_z, min-max scaled with the training windows' range.
* :class:`FeatureBaseline`: hand-made statistical + spectral features per channel and a seeded
  scikit-learn regressor.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.integrate
import scipy.signal
import scipy.stats
from sklearn.ensemble import GradientBoostingRegressor, RandomForestRegressor

from stability_nav.errors import ConfigError, DatasetError, ModelError
from stability_nav.estimator.models import validate_windows
from stability_nav.spec import WINDOW_SPEC


def _check_xy(X: np.ndarray, y: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    x = validate_windows(X, WINDOW_SPEC.shape, DatasetError, "X")
    if y is None:
        return x, None
    arr = np.asarray(y, np.float64)
    if arr.shape != (len(x),) or not np.isfinite(arr).all():
        raise DatasetError(f"y must be a finite ({len(x)},) array matching X, found shape {arr.shape!r}.")
    return x, arr


def _check_fitted(ok: bool, name: str) -> None:
    if not ok:
        raise ModelError(f"{name} is not fitted; call fit(X_train, y_train) before predict.")


class ConstantBaseline:
    """Predicts the mean training label for every window (the MSE of this is the label variance)."""

    def __init__(self) -> None:
        self.value_: float | None = None

    def fit(self, X: np.ndarray, y: np.ndarray) -> ConstantBaseline:
        """Store ``mean(y)``; ``X`` is only validated."""
        _, yy = _check_xy(X, y)
        self.value_ = float(yy.mean())
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(N,) copies of the training mean."""
        _check_fitted(self.value_ is not None, "ConstantBaseline")
        x, _ = _check_xy(X, None)
        return np.full(len(x), self.value_, np.float32)


def band_power(
    signal: np.ndarray, rate_hz: float, band: tuple[float, float] = (1.0, 30.0), nperseg: int | None = None
) -> np.ndarray:
    """Band power of each row: Simpson integral of the Welch PSD between ``band`` edges (inclusive).

    Args:
        signal: (N, L) samples (e.g. accel_z in m/s^2, gravity included; Welch's default constant
            detrend removes the mean per segment).
        rate_hz: Sample rate (Hz).
        band: (low, high) in Hz.
        nperseg: Welch segment length; default ``min(256, L)`` (scipy's default, capped at the window:
            at 200 Hz and 200 samples one Hann segment, 1 Hz resolution).

    Returns:
        (N,) band power in (signal unit)^2.
    """
    sig = np.asarray(signal, np.float64)
    freqs, psd = scipy.signal.welch(sig, fs=rate_hz, nperseg=nperseg or min(256, sig.shape[-1]), axis=-1)
    sel = (freqs >= band[0]) & (freqs <= band[1])
    if sel.sum() < 2:
        raise ConfigError(f"Band {band!r} Hz holds fewer than 2 PSD bins at {rate_hz} Hz; widen it.")
    return scipy.integrate.simpson(psd[..., sel], x=freqs[sel], axis=-1)


class BandPowerBaseline:
    """Castro et al. 2023 vibration cost from raw z-acceleration.

    ``BP`` = Simpson integral of the Welch PSD of the window's raw accel_z between 1 and 30 Hz
    (:func:`band_power`; our windows are 1 s at 200 Hz, Castro used 1 s at 100 Hz);
    ``cost = clip((BP - bp_min) / (bp_max - bp_min), 0, 1)``.

    What is fitted: only ``bp_min_`` and ``bp_max_``, the minimum and maximum BP over the *training
    windows* (Castro's constants 1.42586 / 15.10279 were their dataset's min/max). The labels are not
    used: the method is unsupervised (``y`` is accepted for a uniform API and ignored).

    Args:
        band: Integration band (Hz).
        channel: Channel name in WINDOW_SPEC.
    """

    def __init__(self, band: tuple[float, float] = (1.0, 30.0), channel: str = "accel_z") -> None:
        if channel not in WINDOW_SPEC.channels:
            raise ConfigError(f"Unknown channel {channel!r}; use one of {list(WINDOW_SPEC.channels)}.")
        self.band = band
        self.channel = channel
        self.bp_min_: float | None = None
        self.bp_max_: float | None = None

    def band_power(self, X: np.ndarray) -> np.ndarray:
        """(N,) band power of ``X``'s channel."""
        x, _ = _check_xy(X, None)
        return band_power(x[:, WINDOW_SPEC.channels.index(self.channel)], WINDOW_SPEC.rate_hz, self.band)

    def fit(self, X: np.ndarray, y: np.ndarray | None = None) -> BandPowerBaseline:
        """Fit ``bp_min_``/``bp_max_`` on the training windows (``y`` ignored)."""
        bp = self.band_power(X)
        self.bp_min_, self.bp_max_ = float(bp.min()), float(bp.max())
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(N,) costs in [0, 1]."""
        _check_fitted(self.bp_min_ is not None, "BandPowerBaseline")
        span = max(self.bp_max_ - self.bp_min_, np.finfo(np.float64).tiny)
        return np.clip((self.band_power(X) - self.bp_min_) / span, 0.0, 1.0).astype(np.float32)


#: Frequency bands (Hz) whose Welch power is a feature, per channel.
FEATURE_BANDS: tuple[tuple[float, float], ...] = (
    (0.0, 2.0),
    (2.0, 8.0),
    (8.0, 20.0),
    (20.0, 50.0),
    (50.0, 100.0),
)

#: Names of the per-channel features in the order :func:`window_features` emits them.
FEATURE_NAMES: tuple[str, ...] = (
    "mean",
    "std",
    "rms",
    "skew",
    "kurtosis",
    "ptp",
    *(f"bp_{lo:g}_{hi:g}hz" for lo, hi in FEATURE_BANDS),
    "dominant_hz",
)


def window_features(X: np.ndarray, rate_hz: float = WINDOW_SPEC.rate_hz) -> np.ndarray:
    """Statistical and spectral features of each channel.

    Per channel (order :data:`FEATURE_NAMES`): mean, std, rms, skewness, excess kurtosis (0 for a
    constant channel), peak-to-peak, Welch band power (rectangle sum of the PSD bins in each of
    :data:`FEATURE_BANDS`, lower edge inclusive), and the dominant frequency (argmax of the PSD above 0 Hz).

    Args:
        X: (N, C, L) raw windows.
        rate_hz: Sample rate (Hz).

    Returns:
        (N, C * len(FEATURE_NAMES)) float64, channel-major.
    """
    x = np.asarray(X, np.float64)
    std = x.std(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        skew = np.nan_to_num(scipy.stats.skew(x, axis=-1))
        kurt = np.nan_to_num(scipy.stats.kurtosis(x, axis=-1))
    freqs, psd = scipy.signal.welch(x, fs=rate_hz, nperseg=min(256, x.shape[-1]), axis=-1)
    df = freqs[1] - freqs[0]
    bands = [psd[..., (freqs >= lo) & (freqs < hi)].sum(-1) * df for lo, hi in FEATURE_BANDS]
    dominant = freqs[1:][np.argmax(psd[..., 1:], axis=-1)]
    feats = [x.mean(-1), std, np.sqrt((x**2).mean(-1)), skew, kurt, np.ptp(x, axis=-1), *bands, dominant]
    return np.stack(feats, axis=-1).reshape(len(x), -1)


def _gbr(seed: int) -> GradientBoostingRegressor:
    return GradientBoostingRegressor(
        n_estimators=200, max_depth=3, learning_rate=0.05, subsample=0.8, random_state=seed
    )


def _rf(seed: int) -> RandomForestRegressor:
    return RandomForestRegressor(n_estimators=200, min_samples_leaf=2, random_state=seed, n_jobs=1)


#: Regressors of :class:`FeatureBaseline` by name.
REGRESSORS: dict[str, Callable[[int], object]] = {"gbr": _gbr, "random_forest": _rf}


@dataclass
class FeatureBaseline:
    """IMU features (:func:`window_features`) + a seeded scikit-learn regressor, clipped to [0, 1].

    Attributes:
        regressor: Key of :data:`REGRESSORS`.
        seed: Regressor random state.
        clip: Clip predictions to [0, 1] (the label range).
    """

    regressor: str = "gbr"
    seed: int = 0
    clip: bool = True

    def __post_init__(self) -> None:
        if self.regressor not in REGRESSORS:
            raise ConfigError(f"Unknown regressor {self.regressor!r}; use one of {sorted(REGRESSORS)}.")
        self.model_: object | None = None

    def fit(self, X: np.ndarray, y: np.ndarray) -> FeatureBaseline:
        """Fit the regressor on the training windows' features."""
        x, yy = _check_xy(X, y)
        self.model_ = REGRESSORS[self.regressor](self.seed)
        self.model_.fit(window_features(x), yy)
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(N,) predicted scores."""
        _check_fitted(self.model_ is not None, "FeatureBaseline")
        x, _ = _check_xy(X, None)
        pred = self.model_.predict(window_features(x))
        return (np.clip(pred, 0.0, 1.0) if self.clip else pred).astype(np.float32)


#: Baselines by name: ``factory(seed=0)`` -> an unfitted baseline with default settings (the names are those
#: of the evaluation tables; :func:`stability_nav.estimator.protocol.fit_baselines` fits them all).
BASELINES: dict[str, Callable[..., object]] = {
    "constant": lambda seed=0: ConstantBaseline(),
    "bandpower": lambda seed=0: BandPowerBaseline(),
    "features": lambda seed=0: FeatureBaseline(seed=seed),
}
