"""Tests of stability_nav.estimator.labels windows, velocity and outliers on synthetic recordings with a known truth."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from stability_nav.errors import ConfigError, DatasetError, RecordingError
from stability_nav.estimator.labels.outliers import OutlierConfig, find_outliers
from stability_nav.estimator.labels.velocity import GpsVelocityConfig, interp_bounded, quat_yaw
from stability_nav.estimator.labels.windows import WindowConfig, Windows, body_velocity, make_windows
from stability_nav.recording import GpsStream, ImuStream, VelocityStream
from stability_nav.spec import CHANNELS, WINDOW_SPEC
from tests.support.window_synth import T0_NS, stamps, straight_line, yaw_quat


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


# ---------------------------------------------------------------- GPS velocity


@pytest.mark.parametrize("heading", [0.0, 0.3, 2.5, -2.0])
def test_gps_body_velocity_matches_truth_for_any_heading(rng, heading):
    rec = straight_line(rng, speed_mps=1.2, heading_rad=heading)
    w = make_windows(rec)
    assert w.yaw_source == "imu"
    vx, vy = w.X[:, 6, :], w.X[:, 7, :]
    assert np.abs(vx.mean(axis=1) / 1.2 - 1).max() < 0.03
    assert np.abs(vy.mean(axis=1)).max() < 0.03
    np.testing.assert_allclose(w.speed, 1.2, rtol=0.03)
    np.testing.assert_allclose(w.pose[:, 2], heading, atol=0.01)


def test_gps_course_is_used_without_orientation(rng):
    rec = straight_line(rng, speed_mps=0.5, heading_rad=-1.0, orientation=False)
    rec.odom = None
    w = make_windows(rec)
    assert w.yaw_source == "gps_course"
    np.testing.assert_allclose(w.speed, 0.5, rtol=0.03)
    assert np.abs(w.X[:, 7, :]).max() < 0.02


def test_heading_offset_of_odometry_frame_is_aligned(rng):
    rec = straight_line(rng, heading_rad=2.5, orientation=False, odom_yaw_offset_rad=1.0)
    w = make_windows(rec)
    assert w.yaw_source == "odom"
    assert w.yaw_offset_rad == pytest.approx(1.0, abs=0.02)
    np.testing.assert_allclose(w.speed, 1.0, rtol=0.03)
    unaligned = make_windows(rec, WindowConfig(gps=GpsVelocityConfig(align_heading=False)))
    np.testing.assert_allclose(unaligned.speed, np.cos(1.0), rtol=0.05)


def test_drifting_heading_offset_is_tracked_by_the_moving_window(rng):
    rec = straight_line(rng, duration_s=40.0, heading_rad=0.5, orientation=False)
    od = rec.odom
    drift = 0.6 * (od.t_ns - od.t_ns[0]) * 1e-9 / 40.0  # yaw error growing to 0.6 rad
    rec.odom = replace(od, orientation=yaw_quat(0.5 + drift))
    moving = make_windows(rec, WindowConfig(gps=GpsVelocityConfig(align_window_s=5.0)))
    constant = make_windows(rec, WindowConfig(gps=GpsVelocityConfig(align_window_s=None)))
    vy_moving, vy_constant = np.abs(moving.X[:, 7]).mean(), np.abs(constant.X[:, 7]).mean()
    assert vy_moving < 0.03 < vy_constant
    assert moving.yaw_offset_rad == pytest.approx(0.3, abs=0.05)


def test_geodetic_origin_sets_the_pose_frame(rng):
    rec = straight_line(rng, heading_rad=0.0, gps_noise_m=0.0)
    start = make_windows(rec).pose[0, :2]
    assert np.abs(start).max() < 0.05  # track starts at the origin in metadata
    rec.metadata = {}  # falls back to the first fix, which is the same point here
    np.testing.assert_allclose(make_windows(rec).pose[0, :2], start, atol=1e-6)


def test_gps_velocity_is_never_extrapolated(rng):
    rec = straight_line(rng, duration_s=20.0)
    keep = (rec.gps.t_ns >= T0_NS + 5_000_000_000) & (rec.gps.t_ns <= T0_NS + 15_000_000_000)
    g = rec.gps
    rec.gps = GpsStream(g.t_ns[keep], g.lat_deg[keep], g.lon_deg[keep], g.alt_m[keep])
    w = make_windows(rec)
    assert w.t_start_ns.min() >= rec.gps.t_ns[0] and w.t_end_ns.max() <= rec.gps.t_ns[-1]
    assert w.dropped["no_velocity"] == w.n_candidates - len(w) > 0
    v, _, _ = body_velocity(rec)
    outside = (rec.imu.t_ns < rec.gps.t_ns[0]) | (rec.imu.t_ns > rec.gps.t_ns[-1])
    assert np.isnan(v[outside]).all() and np.isfinite(v[~outside]).all()


def test_gps_gap_drops_windows_across_it(rng):
    rec = straight_line(rng, duration_s=20.0)
    g = rec.gps
    keep = (g.t_ns < T0_NS + 9_000_000_000) | (g.t_ns > T0_NS + 11_000_000_000)
    rec.gps = GpsStream(g.t_ns[keep], g.lat_deg[keep], g.lon_deg[keep], g.alt_m[keep])
    w = make_windows(rec)
    gap = (T0_NS + 9_000_000_000, T0_NS + 11_000_000_000)
    assert not np.any((w.t_end_ns > gap[0]) & (w.t_start_ns < gap[1]))
    assert w.dropped["no_velocity"] >= 4


# ---------------------------------------------------------------- window layout


@pytest.mark.parametrize("stride", [100, 37, 200, 1])
def test_window_count_and_stamps_are_exact(rng, stride):
    rec = straight_line(rng, duration_s=10.0)  # 2000 IMU samples, odometry covers all of them
    w = make_windows(rec, WindowConfig(stride=stride), velocity_source="odom")
    assert len(w) == w.n_candidates == (2000 - 200) // stride + 1
    starts = np.arange(len(w)) * stride
    np.testing.assert_array_equal(w.t_start_ns, rec.imu.t_ns[starts])
    np.testing.assert_array_equal(w.t_end_ns, rec.imu.t_ns[starts + 199])
    np.testing.assert_array_equal(
        w.X[:, 0, :], rec.imu.gyro[starts[:, None] + np.arange(200), 0].astype(np.float32)
    )


def test_channel_order_is_the_window_spec(rng):
    rec = straight_line(rng, duration_s=5.0)
    n = len(rec.imu.t_ns)
    rec.imu = ImuStream(rec.imu.t_ns, np.tile([1.0, 2.0, 3.0], (n, 1)), np.tile([4.0, 5.0, 6.0], (n, 1)))
    v = rec.velocity
    rec.velocity = VelocityStream(v.t_ns, np.tile([7.0, 8.0], (len(v.t_ns), 1)))
    w = make_windows(rec, velocity_source="wheel")
    assert w.X.shape[1:] == WINDOW_SPEC.shape == (8, 200) and w.X.dtype == np.float32
    assert CHANNELS == ("gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z", "vx", "vy")
    for c in range(8):
        assert np.all(w.X[:, c, :] == c + 1), CHANNELS[c]


def test_imu_not_at_200_hz_is_refused(rng):
    rec = straight_line(rng, imu_hz=30.0)
    with pytest.raises(RecordingError, match=r"30\.0 Hz.*resample"):
        make_windows(rec)


def test_recording_shorter_than_one_window(rng):
    rec = straight_line(rng, duration_s=0.9)
    with pytest.raises(DatasetError, match="180 IMU samples.*fewer than one window of 200"):
        make_windows(rec)


def test_missing_velocity_source_and_unknown_name(rng):
    rec = straight_line(rng, duration_s=3.0)
    with pytest.raises(ConfigError, match="'lidar'.*gps, odom, wheel"):
        make_windows(rec, velocity_source="lidar")
    rec.gps = None
    with pytest.raises(RecordingError, match="no GPS fixes.*velocity_source='odom'"):
        make_windows(rec)


def test_nan_and_dropout_windows_are_dropped_and_counted(rng):
    rec = straight_line(rng, duration_s=10.0)
    gyro = rec.imu.gyro.copy()
    gyro[1050, 1] = np.nan  # inside windows starting at 900 and 1000
    t = rec.imu.t_ns.copy()
    t[1500:] += 100_000_000  # 0.1 s dropout between samples 1499 and 1500: only the window at 1400 spans it
    rec.imu = ImuStream(t, gyro, rec.imu.accel, rec.imu.orientation)
    w = make_windows(rec, velocity_source="wheel")
    assert w.dropped["non_finite"] == 2
    assert w.dropped["imu_gap"] == 1
    assert w.dropped["no_velocity"] == 1  # the shifted last window ends after the wheel stream
    assert len(w) == w.n_candidates - 4
    assert np.isfinite(w.X).all()


def test_all_windows_dropped_says_why(rng):
    rec = straight_line(rng, duration_s=5.0)
    rec.velocity = VelocityStream(rec.velocity.t_ns[:5], rec.velocity.v_body[:5])
    with pytest.raises(DatasetError, match=r"all 9 candidate windows were dropped \(no_velocity 9\)"):
        make_windows(rec, velocity_source="wheel")


def test_interp_bounded_gaps_and_edges():
    t = np.array([0.0, 1.0, 2.0, 5.0])
    v = np.array([0.0, 10.0, 20.0, 50.0])
    out = interp_bounded(t, v, np.array([-0.1, 0.0, 0.5, 2.0, 3.0, 5.0, 5.1]), max_gap=1.5)
    np.testing.assert_allclose(out, [np.nan, 0.0, 5.0, 20.0, np.nan, 50.0, np.nan])


def test_quat_yaw():
    yaw = np.array([0.0, 1.0, -2.5, 3.0])
    z = np.zeros(4)
    q = np.column_stack([z, z, np.sin(yaw / 2), np.cos(yaw / 2)])
    np.testing.assert_allclose(quat_yaw(q), yaw, atol=1e-12)


# ---------------------------------------------------------------- outliers


def _windows(t_start_s, speed_abs, yaw_rate, heading=None) -> Windows:
    n = len(t_start_s)
    t0 = np.asarray(stamps(np.asarray(t_start_s, float)))
    z = np.zeros(n)
    return Windows(
        X=np.zeros((n, 8, 200), np.float32),
        t_start_ns=t0,
        t_end_ns=t0 + 995_000_000,
        pose=np.zeros((n, 3)),
        speed=np.asarray(speed_abs, float),
        speed_abs=np.asarray(speed_abs, float),
        yaw_rate=np.asarray(yaw_rate, float),
        heading_change=z if heading is None else np.asarray(heading, float),
        imu_t0_ns=T0_NS,
        velocity_source="gps",
        yaw_source="imu",
        yaw_offset_rad=0.0,
        n_candidates=n,
        dropped={},
    )


def test_each_outlier_rule_drops_the_right_windows():
    w = _windows(
        t_start_s=[0.0, 2.5, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0],
        speed_abs=[1.0, 1.0, 1.0, 0.1, 1.0, 1.0, 1.0, 0.19],
        yaw_rate=[0.0, 0.0, 0.0, 0.0, 0.4, -0.3, 0.0, 0.0],
        heading=[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.5, 0.0],
    )
    rep = find_outliers(
        w, OutlierConfig(boot_s=3.0, min_speed_mps=0.2, max_yaw_rate_radps=0.25, max_heading_change_rad=0.3)
    )
    np.testing.assert_array_equal(rep.keep, [False, False, True, False, False, False, False, False])
    assert rep.counts == {"boot": 2, "stationary": 2, "alignment": 3}
    assert (rep.n_kept, rep.n_dropped) == (1, 7)
    assert "kept 1/8" in rep.summary()


def test_outlier_rules_can_be_disabled_and_tuned():
    w = _windows([0.0, 5.0, 6.0], [0.1, 1.0, 1.0], [0.0, 0.4, 0.0], heading=[0.0, 0.4, 0.0])
    rep = find_outliers(
        w,
        OutlierConfig(boot_s=None, min_speed_mps=None, max_yaw_rate_radps=None, max_heading_change_rad=None),
    )
    assert rep.keep.all() and sum(rep.counts.values()) == 0
    rep = find_outliers(
        w, OutlierConfig(boot_s=0.5, min_speed_mps=0.05, max_yaw_rate_radps=0.5, max_heading_change_rad=0.5)
    )
    assert rep.counts == {"boot": 1, "stationary": 0, "alignment": 0}
    with pytest.raises(ConfigError, match="boot_s must be >= 0"):
        OutlierConfig(boot_s=-1.0)


def test_outliers_end_to_end_stationary_then_driving(rng):
    rec = straight_line(rng, duration_s=12.0, speed_mps=lambda t: np.where(t < 4.0, 0.0, 1.0))
    w = make_windows(rec, velocity_source="wheel")
    rep = find_outliers(w, OutlierConfig(boot_s=1.0))
    starts_s = (w.t_start_ns - T0_NS) * 1e-9
    assert rep.counts["boot"] == int((starts_s < 1.0).sum()) == 2
    still = starts_s + 0.995 <= 4.0  # wholly before the robot moves
    assert not rep.keep[still].any() and rep.keep[starts_s >= 4.0].all()


def test_window_config_validation():
    with pytest.raises(ConfigError, match="stride must be an integer >= 1"):
        WindowConfig(stride=0)
    with pytest.raises(ConfigError, match="smooth_s must be > 0"):
        GpsVelocityConfig(smooth_s=0.0)
    assert replace(WindowConfig(), stride=50).stride == 50


# ---------------------------------------------------------------- real data

HUSKY_BAG = (
    Path(__file__).resolve().parents[2] / ".." / "shared" / "testdata" / "rosbag" / "husky_outdoor_gps.bag"
)


@pytest.fixture(scope="module")
def husky():
    if not HUSKY_BAG.is_file():
        pytest.skip(f"real Husky bag not found at {HUSKY_BAG} (shared test data absent)")
    from stability_nav.io.mounting import HUSKY_OUTDOOR_MOUNTING
    from stability_nav.io.readers import read_recording
    from stability_nav.topics import Topics

    topics = Topics(
        imu="/imu/data", gps="/fix", odom="/husky_velocity_controller/odom", image="", camera_info=""
    )
    with pytest.raises(RecordingError, match="Hz"):  # 30 Hz IMU: refused without resampling
        read_recording(HUSKY_BAG, topics=topics, imu_to_body=HUSKY_OUTDOOR_MOUNTING)
    return read_recording(HUSKY_BAG, topics=topics, imu_to_body=HUSKY_OUTDOOR_MOUNTING, resample=True)


def test_real_husky_gps_velocity_agrees_with_odometry(husky):
    """2.5 Hz non-RTK GPS vs 10 Hz wheel odometry of a real 395 s drive (agreement is GPS-noise limited)."""
    v_gps, _, yaw_source = body_velocity(husky, velocity_source="gps")
    v_odom, _, _ = body_velocity(husky, velocity_source="odom")
    ok = np.isfinite(v_gps).all(axis=1) & np.isfinite(v_odom).all(axis=1)
    assert yaw_source == "imu" and ok.mean() > 0.99
    mae = np.abs(v_gps[ok] - v_odom[ok]).mean(axis=0)
    r = np.corrcoef(v_gps[ok, 0], v_odom[ok, 0])[0, 1]
    assert mae[0] < 0.25 and mae[1] < 0.3 and r > 0.5
    assert v_gps[ok, 0].mean() == pytest.approx(v_odom[ok, 0].mean(), rel=0.12)
    w = make_windows(husky)
    assert len(w) > 700 and w.X.shape[1:] == (8, 200) and np.isfinite(w.X).all()
    assert np.median(w.X[:, 5]) == pytest.approx(9.8, abs=0.3)  # gravity on body +z after mounting
    rep = find_outliers(w)
    assert rep.counts["stationary"] > 10 and rep.counts["alignment"] > 10  # the stop near 235 s, the turns
    assert 0.8 * len(w) < rep.n_kept < len(w)
