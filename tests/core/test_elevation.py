"""Range hits stamped by scan and the elevation patches cut from them: time cut, cell means, NaN, frame edges."""

from __future__ import annotations

import numpy as np
import pytest

from stability_nav.elevation import HitLog, patches_before
from stability_nav.errors import ConfigError
from stability_nav.grid import Grid, cut_patches

FRAME = (0.1, (0.0, 0.0), (40, 50))  # 5 m x 4 m at 0.1 m


def _log() -> HitLog:
    log = HitLog()
    log.add(100, np.array([[1.05, 1.05, 0.2], [1.05, 1.05, 0.4], [1.25, 1.05, 1.0]]))  # two hits in one cell
    log.add(200, np.array([[1.05, 1.05, 0.9], [3.0, 2.0, -0.5]]))
    log.add(300, np.empty((0, 3)))
    return log


def test_patch_is_the_mean_of_the_hits_of_the_scans_up_to_the_instant():
    log = _log()
    xy = np.array([[1.05, 1.05], [1.05, 1.05], [1.05, 1.05]])
    elev, count = patches_before(log, FRAME, xy, np.array([99, 150, 250]), patch_cells=5)
    assert elev.shape == count.shape == (3, 5, 5) and elev.dtype == np.float32
    assert np.isnan(elev[0]).all() and count[0].sum() == 0  # before the first scan: nothing sensed
    assert elev[1, 2, 2] == pytest.approx(0.3) and count[1, 2, 2] == 2  # scan 1 only
    assert elev[1, 2, 4] == pytest.approx(1.0)  # cell (10, 12): two columns to the right
    assert elev[2, 2, 2] == pytest.approx((0.2 + 0.4 + 0.9) / 3) and count[2, 2, 2] == 3
    assert np.isnan(elev[2]).sum() == 25 - 2  # every other cell unknown


def test_patches_match_a_grid_of_the_same_hits_cut_around_the_same_points():
    rng = np.random.default_rng(0)
    log = HitLog()
    for k in range(4):
        pts = np.column_stack([rng.uniform(-0.5, 5.5, 400), rng.uniform(-0.5, 4.5, 400), rng.normal(0, 0.1, 400)])
        log.add(k * 100, pts)
    _, scan, pts = log.arrays()
    xy = rng.uniform(0, 5, (30, 2))
    xy[:, 1] *= 0.8
    elev, _ = patches_before(log, FRAME, xy, np.full(30, 10**6), patch_cells=7)
    # the grid of all hits, accumulated the same way: the mean per cell
    cols, rows = np.floor(pts[:, 0] / 0.1).astype(int), np.floor(pts[:, 1] / 0.1).astype(int)
    ok = (rows >= 0) & (rows < 40) & (cols >= 0) & (cols < 50)
    s = np.zeros((40, 50))
    n = np.zeros((40, 50))
    np.add.at(s, (rows[ok], cols[ok]), pts[ok, 2].astype(np.float64))
    np.add.at(n, (rows[ok], cols[ok]), 1)
    with np.errstate(invalid="ignore"):
        grid = Grid(0.1, (0.0, 0.0), {"elevation": np.where(n > 0, s / n, np.nan)})
    cut = cut_patches(grid, ["elevation"], xy[:, 0], xy[:, 1], 7)[:, 0]
    np.testing.assert_allclose(elev, cut, atol=1e-6, equal_nan=True)


def test_cells_beyond_the_frame_are_unknown():
    log = _log()
    elev, count = patches_before(log, FRAME, np.array([[0.05, 0.05]]), np.array([10**6]), patch_cells=5)
    assert np.isnan(elev[0, :2]).all() and np.isnan(elev[0, :, :2]).all() and count[0, :2].sum() == 0


def test_no_window_gives_no_patch():
    elev, count = patches_before(_log(), FRAME, np.empty((0, 2)), np.empty(0, np.int64), patch_cells=5)
    assert elev.shape == (0, 5, 5) and count.shape == (0, 5, 5)


def test_bad_input_is_refused():
    log = HitLog()
    log.add(100, np.zeros((1, 3)))
    with pytest.raises(ConfigError, match="comes before"):
        log.add(50, np.zeros((1, 3)))
    with pytest.raises(ConfigError, match=r"\(N, 3\)"):
        log.add(200, np.zeros((4, 2)))
    with pytest.raises(ConfigError, match="patch_cells"):
        patches_before(log, FRAME, np.zeros((1, 2)), np.zeros(1, np.int64), patch_cells=1)
    with pytest.raises(ConfigError, match="instants"):
        patches_before(log, FRAME, np.zeros((2, 2)), np.zeros(1, np.int64), patch_cells=5)
    with pytest.raises(ConfigError, match="budget"):
        patches_before(log, FRAME, np.zeros((2000, 2)), np.zeros(2000, np.int64), patch_cells=255)


def test_merged_maps_are_the_mean_of_every_drive_s_hits():
    from stability_nav.elevation import merge_elevation
    from stability_nav.envs.range_sensor import ElevationMapper

    rng = np.random.default_rng(3)
    parts = [np.column_stack([rng.uniform(0, 4, n), rng.uniform(0, 3, n), rng.normal(0, 0.2, n)]) for n in (300, 50)]
    one, drives = ElevationMapper((0.0, 0.0), (4.0, 3.0), 0.25), []
    for pts in parts:
        m = ElevationMapper((0.0, 0.0), (4.0, 3.0), 0.25)
        m.integrate(pts)
        one.integrate(pts)
        drives.append(m.grid())
    merged, expected = merge_elevation(drives), one.grid()
    assert merged.shape == expected.shape and merged.frame_id == "odom"
    np.testing.assert_allclose(merged.layers["elevation"], expected.layers["elevation"], rtol=1e-5, equal_nan=True)
    np.testing.assert_array_equal(merged.layers["elevation_count"], expected.layers["elevation_count"])
    known = np.isfinite(drives[1].layers["elevation"])
    assert np.isnan(drives[1].layers["elevation"]).any() and np.isfinite(merged.layers["elevation"][known]).all()


def test_merging_refuses_other_frames_and_nothing():
    from stability_nav.elevation import merge_elevation

    a = Grid(0.1, (0.0, 0.0), {"elevation": np.zeros((4, 5)), "elevation_count": np.ones((4, 5))})
    b = Grid(0.1, (0.5, 0.0), {"elevation": np.zeros((4, 5)), "elevation_count": np.ones((4, 5))})
    with pytest.raises(ConfigError, match="different frames"):
        merge_elevation([a, b])
    with pytest.raises(ConfigError, match="no elevation map"):
        merge_elevation([])
    with pytest.raises(ConfigError, match="lacks layers"):
        merge_elevation([Grid(0.1, (0.0, 0.0), {"elevation": np.zeros((4, 5))})])
