"""Synthetic recordings for the window / dataset tests (a helper, not a test module)."""

from __future__ import annotations

from typing import Callable

import numpy as np
import pymap3d

from stability_nav.recording import GpsStream, ImuStream, OdomStream, Recording, VelocityStream

ORIGIN = {"lat_deg": 42.3765, "lon_deg": -71.1474, "alt_m": 10.0}
T0_NS = 1_700_000_000_000_000_000


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    """(N,) yaw (rad) -> (N, 4) quaternions (x, y, z, w)."""
    z = np.zeros_like(yaw)
    return np.column_stack([z, z, np.sin(yaw / 2), np.cos(yaw / 2)])


def stamps(t_s: np.ndarray) -> np.ndarray:
    return T0_NS + np.round(np.asarray(t_s) * 1e9).astype(np.int64)


def straight_line(
    rng: np.random.Generator,
    *,
    duration_s: float = 20.0,
    speed_mps: float | Callable[[np.ndarray], np.ndarray] = 1.0,
    heading_rad: float = 0.3,
    imu_hz: float = 200.0,
    gps_hz: float = 10.0,
    gps_noise_m: float = 0.01,
    orientation: bool = True,
    odom_yaw_offset_rad: float = 0.0,
    metadata: dict | None = None,
    source: str = "synthetic",
) -> Recording:
    """A robot driving a straight line (ENU heading ``heading_rad``) at ``speed_mps`` (constant or a function
    of time), with IMU (200 Hz), GPS (10 Hz), odometry and wheel velocity (50 Hz, covering the whole IMU
    span) all derived from the same truth. ``odom_yaw_offset_rad`` rotates the odometry frame."""
    speed = speed_mps if callable(speed_mps) else (lambda t: np.full_like(t, float(speed_mps)))
    fine = np.arange(0.0, duration_s + 0.5, 1e-3)
    dist = np.concatenate([[0.0], np.cumsum(0.5 * (speed(fine[1:]) + speed(fine[:-1])) * 1e-3)])
    t_imu = np.arange(int(round(duration_s * imu_hz))) / imu_hz
    n = len(t_imu)
    gyro = 0.01 * rng.standard_normal((n, 3))
    accel = np.array([0.0, 0.0, 9.81]) + 0.05 * rng.standard_normal((n, 3))
    quat = yaw_quat(np.full(n, heading_rad)) if orientation else None
    imu = ImuStream(stamps(t_imu), gyro, accel, quat)
    t_gps = np.arange(0.0, duration_s, 1.0 / gps_hz)
    d = np.interp(t_gps, fine, dist)
    e = d * np.cos(heading_rad) + gps_noise_m * rng.standard_normal(len(t_gps))
    nn = d * np.sin(heading_rad) + gps_noise_m * rng.standard_normal(len(t_gps))
    lat, lon, alt = pymap3d.enu2geodetic(
        e, nn, np.zeros_like(e), ORIGIN["lat_deg"], ORIGIN["lon_deg"], ORIGIN["alt_m"]
    )
    gps = GpsStream(stamps(t_gps), lat, lon, alt)
    meta = {"geodetic_origin": ORIGIN} if metadata is None else dict(metadata)
    rec = Recording(source=source, imu=imu, gps=gps, metadata=meta)
    t_od = np.arange(0.0, duration_s + 0.02, 0.02)
    m, v, d_od = len(t_od), speed(t_od), np.interp(t_od, fine, dist)
    yaw_od = heading_rad + odom_yaw_offset_rad
    pos = np.column_stack([d_od * np.cos(yaw_od), d_od * np.sin(yaw_od), np.zeros(m)])
    lin = np.column_stack([v, np.zeros(m), np.zeros(m)])
    rec.odom = OdomStream(stamps(t_od), pos, yaw_quat(np.full(m, yaw_od)), lin, np.zeros((m, 3)))
    rec.velocity = VelocityStream(stamps(t_od), lin[:, :2].copy())
    return rec
