"""Nav2 exports and the plan figure."""

from __future__ import annotations

import numpy as np

from stability_nav.grid import read_map_server
from stability_nav.planners.costmap import StabilityCostmap
from stability_nav.planners.nav2 import (
    costmap_values,
    plan_figure,
    speed_mask_values,
    write_nav2_costmap,
    write_speed_mask,
)


def _cm():
    # cells: r=0 everywhere; r=1 at 1.5 m/s only; r=0.5; rough at the lowest speed; unknown
    r = np.array([[0.0] * 3, [0.0, 0.0, 1.0], [0.5] * 3, [0.9] * 3, [np.nan] * 3], np.float32).T
    return StabilityCostmap([0.5, 1.0, 1.5], r.reshape(3, 1, 5), 0.5, (1.0, 2.0))


def test_nav2_cost_values():
    cm = _cm()
    assert costmap_values(cm, 1.0)[0].tolist() == [1, 252, 127, 227, 255]  # round(1 + 251 r) at the limit
    assert costmap_values(cm, 0.6)[0].tolist() == [1, 1, 127, 254, 255]
    assert costmap_values(cm, 0.3, unknown="optimistic")[0].tolist() == [1, 1, 254, 254, 255]


def test_speed_mask_percent_of_max_speed():
    cm = _cm()
    assert speed_mask_values(cm, 0.6, max_speed_mps=1.5)[0].tolist() == [100, 67, 100, 1, 0]
    assert speed_mask_values(cm, 0.6, max_speed_mps=2.0)[0].tolist() == [75, 50, 75, 1, 0]


def test_exports_are_map_server_files(tmp_path):
    cm = _cm()
    yml, pgm = write_nav2_costmap(tmp_path / "nav2_costmap.yaml", cm, 0.6)
    img, meta = read_map_server(yml)
    np.testing.assert_array_equal(img, costmap_values(cm, 0.6))
    assert meta["origin"] == [1.0, 2.0, 0.0] and meta["resolution"] == 0.5 and meta["image"] == "nav2_costmap.pgm"
    img, _ = read_map_server(write_speed_mask(tmp_path / "speed_mask.yaml", cm, 0.6, 1.5)[0])
    assert img.max() <= 100


def test_plan_figure(tmp_path):
    cm = _cm()
    wp = np.array([[1.2, 2.2, 0.0, 1.5], [2.0, 2.2, 0.0, 1.0], [3.2, 2.3, 0.0, 0.5]])
    png = plan_figure(tmp_path / "p.png", cm, 0.6, wp, np.array([0.0, 1.0, 0.0]))
    assert png.read_bytes()[:4] == b"\x89PNG"
