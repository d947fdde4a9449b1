"""A free drive holding one command (``DriveConfig.constant``) and the ``after_step`` hook of a trial."""

from __future__ import annotations

import numpy as np

from stability_nav.envs.drives import DriveConfig, run_drive
from stability_nav.envs.physics_metrics import StabilityMeter
from stability_nav.envs.sim import MemorySink
from stability_nav.envs.trial import TrialConfig, run_trial
from stability_nav.marker import MarkerSpec
from stability_nav.terrain import TERRAIN_CLASSES


def test_constant_drive_holds_its_command():
    cfg = DriveConfig.constant(TERRAIN_CLASSES["pavement"], 1.0, 0.5, duration_s=4.0, seed=3)
    assert cfg.speed_range_mps == (1.0, 1.0) and cfg.yaw_rate_range_radps == (0.5, 0.5)
    assert cfg.segment_s[0] > cfg.duration_s and cfg.arena_radius_m > cfg.duration_s
    a = run_drive(cfg).arrays()
    t = (a["odom_t"] - a["odom_t"][0]) * 1e-9
    late = t > 2.5  # idle 1 s, then the ramps
    assert np.all(a["odom_ang"][late, 2] > 0.3)  # never turned back: a skid-steer turns less than commanded
    assert 0.8 < np.hypot(*a["odom_lin"][late, :2].T).mean() < 1.1


def _trial() -> TrialConfig:
    return TrialConfig(TERRAIN_CLASSES["dirt"], speed_mps=1.0, seed=1, render=False, marker=MarkerSpec(distance_m=3.5))


def test_after_step_sees_every_step_and_leaves_the_trial_unchanged():
    plain, hooked = MemorySink(), MemorySink()
    run_trial(_trial(), plain)
    seen: list[tuple[int, float]] = []
    meters: list[StabilityMeter] = []

    def hook(sim) -> None:
        if not meters:
            meters.append(StabilityMeter(sim.model, sim.world.robot))
        if sim.n_steps % sim.sensor_every["imu"] == 0:
            seen.append((sim.t_ns, meters[0](sim.data).ltr))

    summary = run_trial(_trial(), hooked, after_step=hook)
    a, b = plain.arrays(), hooked.arrays()
    for key in ("imu_t", "imu_gyro", "imu_accel", "odom_pos"):
        np.testing.assert_array_equal(a[key], b[key])
    assert len(seen) == summary.n_imu
    np.testing.assert_array_equal([t for t, _ in seen], b["imu_t"])  # sampled on the IMU stamps
    assert all(np.isfinite(ltr) and abs(ltr) <= 1 for _, ltr in seen)
