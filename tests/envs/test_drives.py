from __future__ import annotations

import numpy as np

from stability_nav.envs.drives import DriveConfig, run_drive
from stability_nav.estimator.labels.windows import WindowConfig, make_windows
from stability_nav.terrain import TERRAIN_CLASSES


def test_free_drive_turns_stays_in_arena_and_gives_velocity_targets():
    cfg = DriveConfig(terrain=TERRAIN_CLASSES["dirt"], duration_s=12.0, arena_radius_m=3.0)
    sink = run_drive(cfg)
    a = sink.arrays()
    w = make_windows(sink.recording(), WindowConfig(stride=100), velocity_source="odom")  # the bags' windowing
    X6, v = w.X[:, :6], w.X[:, 6:].mean(axis=2)
    assert X6.shape == (len(v), 6, 200) and X6.dtype == np.float32
    # every candidate window has a velocity target but the first, which starts before the first /odom message
    assert w.n_candidates == (len(a["imu_t"]) - 200) // 100 + 1
    assert len(v) == w.n_candidates - 1 and w.dropped["no_velocity"] == 1
    assert np.abs(a["odom_ang"][:, 2]).max() > 0.2  # it turns
    assert np.hypot(a["odom_pos"][:, 0] - cfg.arena_center_m[0], a["odom_pos"][:, 1]).max() < 5.0
    assert 0.1 < v[:, 0].mean() < 1.5
    np.testing.assert_array_equal(a["imu_accel"], run_drive(cfg).arrays()["imu_accel"])  # same seed, same drive
