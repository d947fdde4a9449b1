"""Synthetic recordings for the dataframe / dataset tests (not a test module)."""

from __future__ import annotations

import numpy as np
import pymap3d

from stability_nav.recording import GpsStream, ImuStream, OdomStream, Recording, VelocityStream

ORIGIN = {"lat_deg": 42.3765, "lon_deg": -71.1474, "alt_m": 10.0}
T0_NS = 1_700_000_000_000_000_000


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    """(N,) yaw (rad) -> (N, 4) quaternions (x, y, z, w)."""
    z = np.zeros_like(yaw)
    return np.column_stack([z, z, np.sin(yaw / 2), np.cos(yaw / 2)])


def straight_line(
    rng: np.random.Generator,
    *,
    duration_s: float = 20.0,
    speed_mps: float = 1.0,
    heading_rad: float = 0.3,
    imu_hz: float = 200.0,
    gps_hz: float = 10.0,
    gps_noise_m: float = 0.01,
    orientation: bool = True,
    odom: bool = True,
    wheel: bool = True,
    metadata: dict | None = None,
    source: str = "synthetic",
) -> Recording:
    """A robot driving a straight line at constant speed and heading (ENU), all streams from the same truth."""
    t_imu = np.arange(int(round(duration_s * imu_hz))) / imu_hz
    n = len(t_imu)
    gyro = 0.01 * rng.standard_normal((n, 3))
    accel = np.array([0.0, 0.0, 9.81]) + 0.05 * rng.standard_normal((n, 3))
    quat = yaw_quat(np.full(n, heading_rad)) if orientation else None
    imu = ImuStream(T0_NS + np.round(t_imu * 1e9).astype(np.int64), gyro, accel, quat)
    t_gps = np.arange(0.0, duration_s, 1.0 / gps_hz)
    d = speed_mps * t_gps
    e = d * np.cos(heading_rad) + gps_noise_m * rng.standard_normal(len(t_gps))
    nn = d * np.sin(heading_rad) + gps_noise_m * rng.standard_normal(len(t_gps))
    lat, lon, alt = pymap3d.enu2geodetic(e, nn, np.zeros_like(e), ORIGIN["lat_deg"], ORIGIN["lon_deg"], ORIGIN["alt_m"])
    gps = GpsStream(T0_NS + np.round(t_gps * 1e9).astype(np.int64), lat, lon, alt)
    rec = Recording(source=source, imu=imu, gps=gps, metadata=dict(metadata or {}))
    t_odom = np.arange(0.0, duration_s, 1 / 50.0)
    m = len(t_odom)
    if odom:
        pos = np.column_stack([speed_mps * t_odom * np.cos(heading_rad), speed_mps * t_odom * np.sin(heading_rad),
                               np.zeros(m)])
        lin = np.column_stack([np.full(m, speed_mps), np.zeros(m), np.zeros(m)])
        rec.odom = OdomStream(T0_NS + np.round(t_odom * 1e9).astype(np.int64), pos, yaw_quat(np.full(m, heading_rad)),
                              lin, np.zeros((m, 3)))
    if wheel:
        rec.velocity = VelocityStream(T0_NS + np.round(t_odom * 1e9).astype(np.int64),
                                      np.column_stack([np.full(m, speed_mps), np.zeros(m)]))
    return rec
