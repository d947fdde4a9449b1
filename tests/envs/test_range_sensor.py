"""The simulated range sensor and its elevation map: heights as built, range limit, occlusion, seeds, config."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from stability_nav.envs.heightfield import Heightfield
from stability_nav.envs.range_sensor import ElevationMapper, RangeSensor, RangeSensorConfig
from stability_nav.envs.sim import RobotSim
from stability_nav.envs.terrain_world import realise_map
from stability_nav.errors import ConfigError
from stability_nav.grid import Grid, read_map_server
from stability_nav.maps import TerrainMap

START = (3.0, 6.0)
CONFIG = RangeSensorConfig(max_range_m=4.0, range_noise_m=0.01)


@pytest.fixture(scope="module")
def pavement():
    tmap = TerrainMap(np.zeros((24, 24), np.int16), ("pavement",), 0.5, start=(*START, 0.0), goal=(9.0, 6.0, 0.0))
    return realise_map(tmap, seed=0, texture=False)


def _map(world, hf: Heightfield, seed: int = 1, config: RangeSensorConfig = CONFIG, scans: int = 3) -> Grid:
    sim = RobotSim(world, heightfield=hf, start_xy_m=START)
    sensor = RangeSensor(sim.model, config, np.random.default_rng(seed))
    mapper = ElevationMapper((0.0, 0.0), (12.0, 12.0), resolution_m=0.1)
    for _ in range(scans):
        mapper.integrate(sensor.scan(sim.data))
    return mapper.grid()


def test_sensed_elevation_matches_the_heightfield_within_noise(pavement):
    g = _map(pavement.world, pavement.heightfield)
    elev, count = g.layers["elevation"], g.layers["elevation_count"]
    seen = np.isfinite(elev)
    assert seen.sum() > 200
    assert np.array_equal(seen, count > 0)
    xs, ys = g.cell_centres()
    gx, gy = np.meshgrid(xs, ys)
    truth = pavement.heightfield.height_at(gx[seen], gy[seen])
    err = elev[seen] - truth
    # range noise (1 cm sd, projected on z) plus the surface's variation within a 0.1 m cell
    assert np.abs(np.median(err)) < 0.003
    assert np.percentile(np.abs(err), 95) < 0.02


def test_noise_free_hits_lie_on_the_surface(pavement):
    sim = RobotSim(pavement.world, heightfield=pavement.heightfield, start_xy_m=START)
    pts = RangeSensor(sim.model, dataclasses.replace(CONFIG, range_noise_m=0.0)).scan(sim.data)
    assert pts.shape[1] == 3 and len(pts) > 100
    assert np.abs(pts[:, 2] - pavement.heightfield.height_at(pts[:, 0], pts[:, 1])).max() < 1e-3


def test_nothing_beyond_max_range_or_outside_the_field_of_view(pavement):
    g = _map(pavement.world, pavement.heightfield)
    xs, ys = g.cell_centres()
    gx, gy = np.meshgrid(xs, ys)
    seen = np.isfinite(g.layers["elevation"])
    sensor_x = START[0] + CONFIG.mount_x_m
    dist = np.hypot(gx - sensor_x, gy - START[1])
    assert not seen[dist > CONFIG.max_range_m + 0.15].any()  # half a cell diagonal of slack, plus noise
    assert not seen[gx < START[0]].any()  # behind the robot: outside the 90 deg field of view
    ahead = (dist < CONFIG.max_range_m - 0.5) & (gx > sensor_x + 1.0) & (np.abs(gy - START[1]) < 0.5)
    assert seen[ahead].mean() > 0.2  # the rays' rows and columns fan out: not every cell ahead is hit


def test_cells_behind_a_wall_stay_unknown(pavement):
    hf = pavement.heightfield
    xs = hf.x0_m + hf.cell_m * np.arange(hf.heights_m.shape[1])
    heights = hf.heights_m.copy()
    wall = (xs >= 5.0) & (xs <= 5.3)
    heights[:, wall] = 0.3  # a kerb-like bump below the sensor (0.5 m up), so its top is seen
    walled = Heightfield(heights, hf.x0_m, hf.y0_m, hf.cell_m)
    dense = dataclasses.replace(CONFIG, n_vertical=64)  # rows close enough to land on the 0.25 m top
    open_map = _map(pavement.world, hf, config=dense).layers["elevation"]
    wall_map = _map(pavement.world, walled, config=dense).layers["elevation"]
    cx, cy = _map(pavement.world, hf, scans=1).cell_centres()
    band = np.abs(cy - START[1]) < 0.5
    shadow = np.zeros(open_map.shape, bool)
    shadow[np.ix_(band, (cx > 5.45) & (cx < 7.0))] = True
    assert np.isfinite(open_map[shadow]).sum() > 10  # seen without the wall
    assert not np.isfinite(wall_map[shadow]).any()  # hidden by it
    top = (cx > 5.08) & (cx < 5.22)  # cells wholly on the top
    seen_top = wall_map[np.ix_(band, top)]
    assert np.isfinite(seen_top).any()
    assert np.nanmedian(seen_top) == pytest.approx(0.3, abs=0.02)


def test_the_same_seed_gives_the_same_map(pavement, tmp_path):
    a = _map(pavement.world, pavement.heightfield, seed=7)
    b = _map(pavement.world, pavement.heightfield, seed=7)
    c = _map(pavement.world, pavement.heightfield, seed=8)
    assert np.array_equal(a.layers["elevation"], b.layers["elevation"], equal_nan=True)
    assert not np.array_equal(a.layers["elevation"], c.layers["elevation"], equal_nan=True)
    back = Grid.load(a.save(tmp_path / "elev.npz"))
    assert np.array_equal(back.layers["elevation"], a.layers["elevation"], equal_nan=True)
    assert set(back.layers) == {"elevation", "elevation_count"}


def test_nav2_export_marks_unknown_cells(pavement, tmp_path):
    sim = RobotSim(pavement.world, heightfield=pavement.heightfield, start_xy_m=START)
    mapper = ElevationMapper((0.0, 0.0), (12.0, 12.0))
    mapper.integrate(RangeSensor(sim.model, CONFIG, np.random.default_rng(0)).scan(sim.data))
    yml, _ = mapper.export_nav2(tmp_path / "elev.yaml", z_range_m=(-0.1, 0.1))
    img, meta = read_map_server(yml)
    seen = np.isfinite(mapper.grid().layers["elevation"])
    assert img.shape == mapper.shape and meta["resolution"] == pytest.approx(0.1)
    assert (img[~seen] == 255).all() and (img[seen] < 255).all()


def test_scan_if_due_follows_the_rate(pavement):
    sim = RobotSim(pavement.world, heightfield=pavement.heightfield, start_xy_m=START)
    sensor = RangeSensor(sim.model, dataclasses.replace(CONFIG, rate_hz=10.0))
    assert sensor.scan_if_due(sim.data, 0.0) is not None
    assert sensor.scan_if_due(sim.data, 0.05) is None
    assert sensor.scan_if_due(sim.data, 0.1) is not None


@pytest.mark.parametrize(
    "bad",
    [
        {"max_range_m": -1.0},
        {"n_horizontal": 0},
        {"n_vertical": 0},
        {"range_noise_m": -0.01},
        {"rate_hz": 0.0},
        {"hfov_deg": 0.0},
        {"n_horizontal": 2.5},
    ],
)
def test_a_bad_config_is_refused(bad):
    with pytest.raises(ConfigError):
        RangeSensorConfig(**bad)


def test_a_bad_or_oversized_map_is_refused():
    with pytest.raises(ConfigError):
        ElevationMapper((0.0, 0.0), (10.0, 10.0), resolution_m=0.0)
    with pytest.raises(ConfigError, match="budget"):
        ElevationMapper((0.0, 0.0), (1e5, 1e5), resolution_m=0.01)


def _hits() -> np.ndarray:
    """Hits on a 1 m x 1 m map at 0.1 m cells: cell (2, 3) twice, (2, 4) once, (7, 7) once."""
    return np.array([[0.35, 0.25, 1.0], [0.31, 0.22, 3.0], [0.45, 0.25, 5.0], [0.75, 0.75, 7.0]])


def test_integrate_sums_per_cell_and_clear_forgets():
    mapper = ElevationMapper((0.0, 0.0), (1.0, 1.0), resolution_m=0.1)
    assert mapper.integrate(np.vstack([_hits(), [[5.0, 5.0, 1.0], [np.nan, 0.5, 1.0]]])) == 4  # outside, NaN
    mapper.integrate(_hits()[:1])
    g = mapper.grid()
    assert g.layers["elevation"][2, 3] == pytest.approx((1.0 + 3.0 + 1.0) / 3)
    assert g.layers["elevation_count"][2, 3] == 3 and g.layers["elevation"][7, 7] == 7.0
    assert np.isfinite(g.layers["elevation"]).sum() == 3
    mapper.clear()
    assert not np.isfinite(mapper.grid().layers["elevation"]).any()


def test_sample_reads_the_sensed_cell_nearest_the_point():
    mapper = ElevationMapper((0.0, 0.0), (1.0, 1.0), resolution_m=0.1)
    mapper.integrate(_hits())
    x = np.array([0.35, 0.46, 0.55, 0.39, 0.75, 0.95, -0.5])
    y = np.array([0.25, 0.25, 0.25, 0.25, 0.95, 0.95, 0.25])
    elev, count = mapper.sample(x, y, cells=1)  # the cell holding the point only
    np.testing.assert_allclose(elev, [2.0, 5.0, np.nan, 2.0, np.nan, np.nan, np.nan])
    np.testing.assert_array_equal(count, [2, 1, 0, 2, 0, 0, 0])
    elev3, count3 = mapper.sample(x, y, cells=3)
    # its own cell first; else the nearest sensed cell within one cell; nothing beyond
    np.testing.assert_allclose(elev3, [2.0, 5.0, 5.0, 2.0, np.nan, np.nan, np.nan])
    np.testing.assert_array_equal(count3, [2, 1, 1, 2, 0, 0, 0])
    elev5, _ = mapper.sample(np.array([0.41]), np.array([0.45]), cells=5)  # (4, 4): (2, 4) is nearer than (2, 3)
    assert elev5[0] == 5.0
    with pytest.raises(ConfigError, match="odd"):
        mapper.sample(x, y, cells=2)


def test_patches_are_the_cells_cut_patches_cuts_from_the_grid():
    from stability_nav.grid import cut_patches

    mapper = ElevationMapper((0.0, 0.0), (1.0, 1.0), resolution_m=0.1)
    mapper.integrate(_hits())
    x, y = np.array([0.35, 0.05, 0.95, 3.0]), np.array([0.25, 0.05, 0.95, 3.0])
    for p in (1, 4, 5):
        want = cut_patches(mapper.grid(), ["elevation"], x, y, p)[:, 0]
        np.testing.assert_array_equal(mapper.patches(x, y, p), want)
