"""Core terrain maps and grids (stability_nav.maps, stability_nav.grid)."""

from __future__ import annotations

import numpy as np
import pytest

from stability_nav.errors import ConfigError
from stability_nav.grid import Grid, read_map_server, world_to_cell, write_map_server
from stability_nav.maps import TerrainMap, generate_terrain_map
from stability_nav.terrain import TerrainSpec


def test_same_seed_same_map_and_different_seed_differs():
    a, b, c = generate_terrain_map(5), generate_terrain_map(5), generate_terrain_map(6)
    assert np.array_equal(a.classes, b.classes) and a.start == b.start and a.goal == b.goal
    assert not np.array_equal(a.classes, c.classes)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_rough_ground_crosses_the_straight_line_and_a_smooth_detour_exists(seed):
    from scipy import ndimage

    m = generate_terrain_map(seed)
    t = np.linspace(0, 1, 400)
    xs = m.start[0] + t * (m.goal[0] - m.start[0])
    ys = m.start[1] + t * (m.goal[1] - m.start[1])
    on_line = m.class_at(xs, ys)
    assert (on_line == m.class_index("dirt_rocks")).mean() > 0.1
    smooth = np.isin(m.classes, [m.class_index("grass"), m.class_index("pavement")])
    labels, _ = ndimage.label(smooth)
    cell = [(int(p[1] / m.resolution_m), int(p[0] / m.resolution_m)) for p in (m.start, m.goal)]
    assert labels[cell[0]] == labels[cell[1]] != 0


def test_terrain_map_round_trip_keeps_user_terrains_and_writes_png(tmp_path):
    gravel = TerrainSpec(name="gravel", roughness_gd0_m3=2e-3, friction=0.7)
    m = generate_terrain_map(2, size_m=12, resolution_m=0.2, smooth=("grass", gravel))
    m.save(tmp_path / "m.npz")
    back = TerrainMap.load(tmp_path / "m.npz")
    assert np.array_equal(back.classes, m.classes) and back.terrains == m.terrains
    assert back.start == m.start and back.goal == m.goal and back.seed == 2
    assert "gravel" in back.class_names
    png = m.save_png(tmp_path / "m.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_unknown_terrain_class_and_bad_indices_are_clear_errors(tmp_path):
    cls = np.zeros((10, 10), int)
    with pytest.raises(ConfigError, match="Unknown terrain 'mud'"):
        TerrainMap(cls, ["grass", "mud"], 0.1, start=(0.1, 0.1), goal=(0.5, 0.5))
    with pytest.raises(ConfigError, match="outside 0..1"):
        TerrainMap(cls + 2, ["grass", "dirt"], 0.1, start=(0.1, 0.1), goal=(0.5, 0.5))
    with pytest.raises(ConfigError, match="goal .* outside the map"):
        TerrainMap(cls, ["grass"], 0.1, start=(0.1, 0.1), goal=(5.0, 0.5))
    with pytest.raises(ConfigError, match="Unknown terrain 'mud'"):
        generate_terrain_map(0, smooth=("grass", "mud"))
    with pytest.raises(ConfigError, match="not a terrain map"):
        np.savez(tmp_path / "x.npz", a=1)
        TerrainMap.load(tmp_path / "x.npz")


def test_grid_round_trip_keeps_nan_and_frame(tmp_path):
    layer = np.arange(12, dtype=np.float32).reshape(3, 4)
    layer[1, 2] = np.nan
    g = Grid(0.25, (1.0, -2.0), {"instability_mean": layer, "count": np.ones((3, 4))}, frame_id="odom")
    g.save(tmp_path / "g.npz")
    back = Grid.load(tmp_path / "g.npz")
    assert back.frame_id == "odom" and back.origin_m == (1.0, -2.0) and back.resolution_m == 0.25
    np.testing.assert_array_equal(back.layers["instability_mean"], layer)
    assert back.layers["count"].dtype == np.float32
    rows, cols, inside = back.world_to_cell([1.1, 1.9, 0.0], [-1.9, -1.3, 0.0])
    assert rows.tolist()[:2] == [0, 2] and cols.tolist()[:2] == [0, 3] and inside.tolist() == [True, True, False]
    with pytest.raises(ConfigError, match="expected \\(3, 4\\)"):
        g.add_layer("bad", np.zeros((4, 3)))
    with pytest.raises(ConfigError, match="resolution"):
        Grid(0.0, (0, 0))


def test_world_to_cell_clips_into_the_grid_and_sends_nan_to_the_first_cell():
    x = [0.0, -0.0, 0.49999, 0.5, 1.99, 2.0, -1e-12, 1e300, np.inf, -np.inf, np.nan, 0.7]
    y = [0.0, 0.3, np.nan, np.inf, -np.inf, 0.74, 0.75, 0.0, 0.1, 0.2, 0.3, -3.0]
    rows, cols, inside = world_to_cell(x, y, 0.5, (0.0, 0.0), (3, 4))  # 3 rows of 0.5 m along y, 4 columns
    assert cols.tolist() == [0, 0, 0, 1, 3, 3, 0, 3, 3, 0, 0, 1]
    assert rows.tolist() == [0, 0, 0, 2, 0, 1, 1, 0, 0, 0, 0, 0]
    assert inside.tolist() == [True, True, False, False, False, False, False, False, False, False, False, False]
    r, c, i = world_to_cell(1.3, 0.2, 0.5, (0.0, 0.0), (3, 4))  # scalars stay scalars
    assert (int(r), int(c), bool(i)) == (0, 2, True) and np.ndim(r) == 0


def test_map_server_pgm_is_flipped_and_round_trips_whitespace_bytes(tmp_path):
    img = np.array([[10, 32, 9], [200, 255, 0]], np.uint8)  # row 0 = smallest y
    yml, pgm = write_map_server(tmp_path / "m.yaml", img, 0.5, (-1.0, 2.0))
    raw = pgm.read_bytes()
    assert raw.startswith(b"P5\n3 2\n255\n") and raw.endswith(bytes([10, 32, 9]))  # top row of the image = y max
    back, meta = read_map_server(yml)
    np.testing.assert_array_equal(back, img)
    assert meta["origin"] == [-1.0, 2.0, 0.0] and meta["resolution"] == 0.5 and meta["mode"] == "raw"
