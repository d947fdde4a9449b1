"""Drives with the range sensor on a terrain map (real MuJoCo, a few seconds each): streams, scans, the sensed map."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from stability_nav.elevation import frame_of, patches_before
from stability_nav.envs.sensed_drive import SensedDriveConfig, sensed_drive
from stability_nav.envs.terrain_world import realise_map
from stability_nav.errors import ConfigError
from stability_nav.maps import TerrainMap, generate_terrain_map
from stability_nav.terrain import TERRAIN_CLASSES

CFG = SensedDriveConfig(duration_s=8.0, seed=1)


@pytest.fixture(scope="module")
def drive():
    tmap = generate_terrain_map(1, size_m=12.0, resolution_m=0.1)
    world = realise_map(tmap, seed=1, texture=False)
    return sensed_drive(tmap, CFG, world=world), world


def test_the_drive_records_the_streams_and_every_scan(drive):
    d, _ = drive
    assert d.status == "completed" and d.drive_s == pytest.approx(8.0, abs=0.11)
    imu_t = d.recording.imu.t_ns
    assert len(imu_t) == pytest.approx(8.0 * 200, abs=2)
    t, scan, pts = d.hits.arrays()
    assert len(t) == pytest.approx(8.0 * CFG.sensor.rate_hz, abs=1)  # one scan per sensor period
    assert np.all(np.diff(t) > 0) and imu_t[0] - 10**7 <= t[0] and t[-1] <= imu_t[-1] + 10**7
    assert pts.shape == (len(scan), 3) and len(pts) > 1000
    odom = d.recording.odom.position
    assert np.hypot(*(odom[-1, :2] - odom[0, :2])) > 3.0  # it drove
    s = d.summary()
    assert s["scans"] == len(t) and s["hits"] == len(pts) and 0 < s["elevation_known_share"] < 1


def test_the_sensed_map_is_the_surface_within_the_range_noise(drive):
    d, world = drive
    g = d.elevation
    elev, count = g.layers["elevation"], g.layers["elevation_count"]
    seen = count >= 2
    assert seen.sum() > 2000 and np.array_equal(np.isfinite(elev), count > 0)
    xs, ys = g.cell_centres()
    gx, gy = np.meshgrid(xs, ys)
    truth = world.heightfield.height_at(gx[seen], gy[seen])
    err = elev[seen] - truth
    # 1 cm range noise and the surface's spread inside a 0.1 m cell (rocks included)
    assert abs(float(np.median(err))) < 0.01 and float(np.percentile(np.abs(err), 90)) < 0.05


def test_what_is_sensed_lies_ahead_of_the_robot(drive):
    d, _ = drive
    t, _, _ = d.hits.arrays()
    x0, y0, yaw = d.terrain_map.start
    heading = np.array([np.cos(yaw), np.sin(yaw)])
    behind = np.array([[x0, y0]]) - 1.0 * heading
    ahead = np.array([[x0, y0]]) + 2.5 * heading
    e_behind, _ = patches_before(d.hits, frame_of(d.elevation), behind, t[:1], 9)
    e_ahead, _ = patches_before(d.hits, frame_of(d.elevation), ahead, t[:1], 9)
    assert np.isnan(e_behind).all()  # the first scan sees nothing behind the start
    assert np.isfinite(e_ahead).mean() > 0.15  # one scan: rows of rays 0.2-0.4 m apart there


def test_class_ids_do_not_reach_what_the_robot_senses():
    """Two maps of one ground under different class ids (two names for one terrain): the same scans, bit for bit;
    another drive seed gives other scans."""
    rocks = TERRAIN_CLASSES["dirt_rocks"]
    same = dataclasses.replace(rocks, name="dirt_rocks_too")
    one = np.zeros((100, 100), np.int16)
    two = one.copy()
    two[:, 50:] = 1
    two[20:40, 10:30] = 1
    kw = dict(resolution_m=0.1, start=(2.0, 5.0, 0.0), goal=(8.0, 5.0, 0.0), seed=4)
    cfg = SensedDriveConfig(duration_s=4.0, seed=3, margin_m=2.5, waypoint_min_m=4.0)
    a = sensed_drive(TerrainMap(one, (rocks, same), **kw), cfg)
    b = sensed_drive(TerrainMap(two, (rocks, same), **kw), cfg)
    c = sensed_drive(TerrainMap(one, (rocks, same), **kw), dataclasses.replace(cfg, seed=4))
    (ta, _, pa), (tb, _, pb), (_, _, pc) = a.hits.arrays(), b.hits.arrays(), c.hits.arrays()
    assert np.array_equal(ta, tb) and np.array_equal(pa, pb)
    assert np.array_equal(a.elevation.layers["elevation"], b.elevation.layers["elevation"], equal_nan=True)
    assert pa.shape != pc.shape or not np.array_equal(pa, pc)


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        ({"duration_s": 0.0}, "duration_s"),
        ({"speeds_mps": (0.5, 3.0)}, "speeds_mps"),
        ({"hold_s": (5.0, 1.0)}, "hold_s"),
        ({"seed": -1}, "seed"),
        ({"map_resolution_m": 5.0}, "map_resolution_m"),
    ],
)
def test_a_bad_config_is_refused(bad, match):
    with pytest.raises(ConfigError, match=match):
        SensedDriveConfig(**bad)


def test_a_map_too_small_for_the_margin_is_refused():
    tmap = TerrainMap(np.zeros((40, 40), np.int16), ("grass",), 0.1, start=(1.0, 2.0, 0.0), goal=(3.0, 2.0, 0.0))
    with pytest.raises(ConfigError, match="margin"):
        sensed_drive(tmap, SensedDriveConfig(duration_s=2.0))
