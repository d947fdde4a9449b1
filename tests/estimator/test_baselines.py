"""Baselines (constant, Castro band power, features + regressor) and evaluation metrics."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from stability_nav.errors import ConfigError, DatasetError, ModelError
from stability_nav.estimator.baselines import (
    BASELINES,
    FEATURE_NAMES,
    BandPowerBaseline,
    ConstantBaseline,
    FeatureBaseline,
    band_power,
    window_features,
)
from stability_nav.estimator.regression_metrics import (
    format_markdown,
    group_table,
    mae,
    mse,
    r2,
    regression_metrics,
    resample_runs,
    spearman,
)

RATE = 200.0
T = np.arange(200) / RATE


def _windows(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Windows whose label is the vibration amplitude on accel_z."""
    rng = np.random.default_rng(seed)
    amp = rng.uniform(0.0, 1.0, n)
    x = rng.normal(0.0, 0.05, (n, 8, 200)).astype(np.float32)
    x[:, 5] = 9.81 + (0.1 + amp[:, None]) * rng.normal(0.0, 2.0, (n, 200))
    return x, amp.astype(np.float32)


def _sine_windows(amplitudes: np.ndarray, freq_hz: float) -> np.ndarray:
    x = np.zeros((len(amplitudes), 8, 200), np.float32)
    x[:, 5] = 9.81 + amplitudes[:, None] * np.sin(2 * np.pi * freq_hz * T)
    return x


def test_constant_baseline_predicts_training_mean() -> None:
    x, y = _windows(10, 0)
    pred = ConstantBaseline().fit(x, y).predict(x[:3])
    np.testing.assert_allclose(pred, np.full(3, y.mean()), rtol=1e-6)
    assert pred.dtype == np.float32


def test_band_power_of_a_sine_is_half_its_squared_amplitude() -> None:
    sig = 9.81 + 2.0 * np.sin(2 * np.pi * 10.0 * T)
    # Simpson on 1 Hz bins weights the three-bin Hann main lobe unevenly: within ~15 % of A^2 / 2.
    assert band_power(sig[None], RATE)[0] == pytest.approx(2.0**2 / 2, rel=0.15)
    doubled = 9.81 + 4.0 * np.sin(2 * np.pi * 10.0 * T)
    assert band_power(doubled[None], RATE)[0] == pytest.approx(4 * band_power(sig[None], RATE)[0], rel=1e-9)
    out_of_band = 2.0 * np.sin(2 * np.pi * 60.0 * T)  # 60 Hz lies outside 1-30 Hz
    assert band_power(out_of_band[None], RATE)[0] < 0.01 * band_power(sig[None], RATE)[0]
    assert band_power(np.full((1, 200), 9.81), RATE)[0] == pytest.approx(0.0, abs=1e-12)  # gravity removed
    with pytest.raises(ConfigError, match="fewer than 2 PSD bins"):
        band_power(sig[None], RATE, band=(10.2, 10.8))


def test_band_power_baseline_scales_with_training_min_max() -> None:
    train = _sine_windows(np.array([0.5, 1.0, 2.0]), 10.0)
    bl = BandPowerBaseline().fit(train, y=np.zeros(3))
    bp = bl.band_power(train)
    assert (bl.bp_min_, bl.bp_max_) == pytest.approx((bp.min(), bp.max()))
    np.testing.assert_allclose(bl.predict(train), [0.0, (bp[1] - bp[0]) / (bp[2] - bp[0]), 1.0], atol=1e-6)
    beyond = bl.predict(_sine_windows(np.array([0.1, 4.0]), 10.0))
    np.testing.assert_array_equal(beyond, [0.0, 1.0])  # clipped outside the training range
    labels_ignored = BandPowerBaseline().fit(train, y=np.ones(3)).predict(train)
    np.testing.assert_array_equal(labels_ignored, bl.predict(train))


def test_band_power_baseline_ranks_vibration() -> None:
    x, y = _windows(60, 1)
    pred = BandPowerBaseline().fit(x[:40]).predict(x[40:])
    assert spearman(y[40:], pred) > 0.9


def test_window_features_values() -> None:
    x = _sine_windows(np.array([2.0]), 25.0)
    feats = window_features(x).reshape(8, len(FEATURE_NAMES))
    az = dict(zip(FEATURE_NAMES, feats[5], strict=True))
    assert az["mean"] == pytest.approx(9.81, abs=1e-4)
    assert az["std"] == pytest.approx(2.0 / np.sqrt(2), rel=1e-3)
    assert az["ptp"] == pytest.approx(4.0, rel=1e-2)
    assert az["dominant_hz"] == pytest.approx(25.0)
    assert az["bp_20_50hz"] > 100 * az["bp_2_8hz"]
    assert feats[0, FEATURE_NAMES.index("kurtosis")] == 0.0  # constant channel: defined as 0, not NaN
    assert window_features(np.zeros((3, 8, 200))).shape == (3, 8 * len(FEATURE_NAMES))


@pytest.mark.parametrize("regressor", ["gbr", "random_forest"])
def test_feature_baseline_learns_and_is_seeded(regressor: str) -> None:
    x, y = _windows(80, 2)
    model = FeatureBaseline(regressor=regressor, seed=0).fit(x[:60], y[:60])
    pred = model.predict(x[60:])
    assert pred.shape == (20,) and float(pred.min()) >= 0.0 and float(pred.max()) <= 1.0
    const = ConstantBaseline().fit(x[:60], y[:60]).predict(x[60:])
    assert mse(y[60:], pred) < 0.25 * mse(y[60:], const)
    again = FeatureBaseline(regressor=regressor, seed=0).fit(x[:60], y[:60]).predict(x[60:])
    np.testing.assert_array_equal(pred, again)


def test_baseline_errors() -> None:
    x, y = _windows(4, 3)
    for name, factory in BASELINES.items():
        with pytest.raises(ModelError, match="is not fitted; call fit"):
            factory().predict(x)
        with pytest.raises(DatasetError, match=r"X must have shape \(N, 8, 200\)"):
            factory().fit(x[:, :6], y)
        if name != "bandpower":
            with pytest.raises(DatasetError, match=r"y must be a finite \(4,\) array"):
                factory().fit(x, y[:2])
    with pytest.raises(ConfigError, match="Unknown regressor 'svm'"):
        FeatureBaseline(regressor="svm")
    with pytest.raises(ConfigError, match="Unknown channel 'accel_w'"):
        BandPowerBaseline(channel="accel_w")


# --------------------------------------------------------------------------------------------- metrics


def test_metric_values() -> None:
    t = np.array([0.0, 0.5, 1.0, 0.25])
    p = np.array([0.1, 0.4, 0.7, 0.25])
    assert mse(t, p) == pytest.approx((0.01 + 0.01 + 0.09) / 4)
    assert mae(t, p) == pytest.approx(0.5 / 4)
    assert r2(t, p) == pytest.approx(1 - 0.11 / np.sum((t - t.mean()) ** 2))
    assert spearman(t, p) == pytest.approx(scipy.stats.spearmanr(t, p).statistic)
    assert np.isnan(r2(np.ones(3), np.arange(3.0))) and np.isnan(spearman(np.ones(3), np.arange(3.0)))
    m = regression_metrics(t, p)
    assert m["n"] == 4 and m["bias"] == pytest.approx(np.mean(p - t))
    with pytest.raises(DatasetError, match="equally long"):
        mse(t, p[:2])


def test_group_table_per_terrain_and_speed() -> None:
    t = np.array([0.1, 0.2, 0.8, 0.9, 0.5, 0.4])
    p = np.array([0.1, 0.3, 0.7, 0.9, 0.5, 0.5])
    terrain = np.array(["dirt", "dirt", "rocks", "rocks", "dirt", "grass"])
    speed = np.array([0.5, 0.5, 1.5, 1.5, 1.0, 0.5])
    rows = group_table(t, p, {"terrain": terrain, "speed": speed})
    keys = [(r["terrain"], r["speed"]) for r in rows]
    assert keys == [("dirt", 0.5), ("dirt", 1.0), ("grass", 0.5), ("rocks", 1.5), ("all", "all")]
    assert rows[0]["n"] == 2 and rows[0]["mse"] == pytest.approx(0.01 / 2)
    assert rows[-1]["mse"] == pytest.approx(mse(t, p))
    table = format_markdown(rows)
    assert table.splitlines()[0].startswith("| terrain | speed | n | mse |") and "| rocks | 1.5 | 2 |" in table
    with pytest.raises(DatasetError, match="Group column 'speed' has shape"):
        group_table(t, p, {"speed": speed[:3]})


def test_resample_runs_draws_whole_runs_with_replacement() -> None:
    run_id = np.array(["b", "a", "b", "c", "a", "b"])
    inverse, draws = resample_runs(run_id, 300, np.random.default_rng(0))
    assert inverse.tolist() == [1, 0, 1, 2, 0, 1]  # runs in sorted order: a, b, c
    assert draws.shape == (300, 3) and np.all(draws.sum(axis=1) == 3)
    assert np.any(draws == 0) and np.any(draws == 3)  # some resamples miss a run, some repeat one
    again = resample_runs(run_id, 300, np.random.default_rng(0))[1]
    assert np.array_equal(draws, again)
