from __future__ import annotations

import numpy as np
from stability_nav.envs.drives import DriveConfig, run_drive, velocity_windows

from stability_nav.terrain import TERRAIN_CLASSES


def test_free_drive_turns_stays_in_arena_and_gives_velocity_targets():
    cfg = DriveConfig(terrain=TERRAIN_CLASSES["dirt"], duration_s=12.0, arena_radius_m=3.0)
    sink = run_drive(cfg)
    a = sink.arrays()
    X6, v = velocity_windows(sink, stride=100)
    assert X6.shape == (len(v), 6, 200) and X6.dtype == np.float32
    assert len(v) == (len(a["imu_t"]) - 200) // 100 + 1
    assert np.abs(a["odom_ang"][:, 2]).max() > 0.2  # it turns
    assert np.hypot(a["odom_pos"][:, 0] - 0.5 * cfg.trial_config().marker.distance_m, a["odom_pos"][:, 1]).max() < 5.0
    assert 0.1 < v[:, 0].mean() < 1.5
    np.testing.assert_array_equal(X6, velocity_windows(run_drive(cfg), stride=100)[0])  # same seed, same drive
