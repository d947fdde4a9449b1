"""StabilityCostmap: file format, validation, velocity limit; instability tables."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stability_nav.errors import CostmapError, PlanningError
from stability_nav.maps import generate_terrain_map
from stability_nav.planners.costmap import StabilityCostmap
from stability_nav.planners.table import InstabilityTable, provisional_table, table_from_labels, table_from_windows


def _cm(inst, speeds=(0.5, 1.0, 1.5)):
    return StabilityCostmap(speeds, np.asarray(inst, np.float32), 0.5, origin_m=(-1.0, 2.0))


def test_npz_round_trip_keeps_everything(tmp_path):
    inst = np.random.default_rng(0).uniform(0, 1, (3, 4, 5)).astype(np.float32)
    inst[1, 2, 3] = np.nan
    cm = StabilityCostmap([0.5, 1.0, 1.5], inst, 0.2, (3.0, -1.0), "odom", {"source": "test"})
    cm.save(tmp_path / "c.npz")
    with np.load(tmp_path / "c.npz") as z:
        assert {"resolution", "origin", "speeds", "instability", "frame_id"} <= set(z.files)
        assert z["instability"].shape == (3, 4, 5) and z["instability"].dtype == np.float32
    back = StabilityCostmap.load(tmp_path / "c.npz")
    np.testing.assert_array_equal(back.instability, inst)
    assert back.frame_id == "odom" and back.origin_m == (3.0, -1.0) and back.resolution_m == 0.2
    assert back.provenance == {"source": "test"} and back.speeds_mps.tolist() == [0.5, 1.0, 1.5]


def test_a_minimal_user_file_loads(tmp_path):
    np.savez(tmp_path / "u.npz", resolution=0.1, origin=[0, 0], speeds=[1.0], instability=np.zeros((1, 3, 3)))
    cm = StabilityCostmap.load(tmp_path / "u.npz")
    assert cm.shape == (3, 3) and cm.frame_id == "map"


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"instability": np.zeros((2, 3, 3))}, "shape \\(K=3, H, W\\)"),
        ({"instability": np.full((3, 3, 3), 1.5)}, "must lie in \\[0, 1\\]"),
        ({"instability": np.full((3, 3, 3), -0.1)}, "must lie in \\[0, 1\\]"),
        ({"instability": np.full((3, 3, 3), np.inf)}, "must lie in \\[0, 1\\]"),
        ({"speeds": [1.0, 0.5, 1.5]}, "strictly ascending"),
        ({"speeds": [0.0, 0.5, 1.5]}, "> 0 m/s"),
        ({"resolution": -1.0}, "resolution"),
        ({"origin": [0.0]}, "origin"),
    ],
)
def test_bad_files_give_one_clear_error(tmp_path, change, match):
    data = {"resolution": 0.1, "origin": [0.0, 0.0], "speeds": [0.5, 1.0, 1.5], "instability": np.zeros((3, 3, 3))}
    data.update(change)
    np.savez(tmp_path / "b.npz", **data)
    with pytest.raises(CostmapError, match=match) as info:
        StabilityCostmap.load(tmp_path / "b.npz")
    assert "\n" not in str(info.value)


def test_missing_keys_and_missing_file(tmp_path):
    np.savez(tmp_path / "m.npz", resolution=0.1, speeds=[1.0])
    with pytest.raises(CostmapError, match="lacks \\['origin', 'instability'\\]"):
        StabilityCostmap.load(tmp_path / "m.npz")
    with pytest.raises(CostmapError, match="Cost map file .* does not exist"):
        StabilityCostmap.load(tmp_path / "none.npz")


def test_velocity_limit_is_the_highest_level_with_all_lower_levels_under_the_threshold():
    # cells: calm, rough at speed, rough already at the lowest speed, non-monotone, unknown
    r = np.array([[0.0, 0.0, 0.0], [0.1, 0.2, 0.5], [0.4, 0.5, 0.6], [0.1, 0.5, 0.2], [np.nan] * 3]).T
    cm = _cm(r.reshape(3, 1, 5))
    v = cm.speed_limit(0.3)[0]
    np.testing.assert_array_equal(v, [1.5, 1.0, 0.0, 0.5, 0.0])
    np.testing.assert_array_equal(cm.traversable(0.3)[0], [True, True, False, True, False])
    assert cm.speed_limit(0.3, unknown="optimistic")[0, 4] == 1.5
    assert cm.speed_limit(0.3, unknown="pessimistic")[0, 4] == 0.0
    assert cm.speed_limit(0.3, unknown=0.25)[0, 4] == 1.5
    assert cm.speed_limit(1.0)[0].tolist() == [1.5] * 4 + [0.0]
    v, r_at = cm.limit_fields(0.3)
    assert r_at[0, 1] == pytest.approx(0.2) and np.isnan(r_at[0, 2])


@pytest.mark.parametrize("thr", [0.0, -0.1, 1.01, float("nan"), "x"])
def test_threshold_outside_0_1_is_rejected(thr):
    with pytest.raises(PlanningError, match="threshold"):
        _cm(np.zeros((3, 2, 2))).speed_limit(thr)


def test_bad_unknown_policy():
    with pytest.raises(CostmapError, match="policy"):
        _cm(np.zeros((3, 2, 2))).speed_limit(0.3, unknown="maybe")


def test_from_terrain_map_uses_the_table_per_class():
    tmap = generate_terrain_map(0, size_m=12, resolution_m=0.25)
    table = provisional_table()
    cm = StabilityCostmap.from_terrain_map(tmap, table)
    assert cm.instability.shape == (len(table.speeds_mps), *tmap.shape)
    k = tmap.class_index("dirt_rocks")
    cell = np.argwhere(tmap.classes == k)[0]
    np.testing.assert_allclose(cm.instability[:, cell[0], cell[1]], table.values_for(["dirt_rocks"])[0], atol=1e-6)
    assert cm.provenance["table"]["method"].startswith("mean estimator prediction")
    short = InstabilityTable(("grass",), [1.0], [[0.1]])
    with pytest.raises(CostmapError, match="no rows for terrain classes"):
        StabilityCostmap.from_terrain_map(tmap, short)


def test_provisional_table_is_monotone_in_speed_and_ordered_by_roughness():
    t = provisional_table()
    assert set(t.classes) == {"pavement", "grass", "dirt", "dirt_rocks"}
    assert np.all(np.diff(t.instability, axis=1) > -0.01)
    means = {c: t.instability[i].mean() for i, c in enumerate(t.classes)}
    assert means["pavement"] < means["grass"] < means["dirt"] < means["dirt_rocks"]
    assert t.n_windows.min() > 0 and "command" in t.provenance


class _FakeEstimator:
    def predict(self, windows):
        return windows[:, 0].mean(axis=1)


def test_table_from_labels_averages_each_class_at_its_nearest_speed_level():
    names = np.array(["dirt", "dirt", "dirt", "grass", "grass", "dirt", "grass"], dtype=object)
    speed = np.array([0.45, 0.75, 1.6, 0.5, 1.2, 0.9, 1.4])  # 0.75 ties to 0.5; 1.2 and 0.9 join 1.0
    label = np.array([0.1, 0.3, 0.6, 0.02, 0.07, 0.5, 0.2])
    t = table_from_labels(names, speed, label, [0.5, 1.0, 1.5], source="test")
    assert t.classes == ("dirt", "grass") and t.speeds_mps.tolist() == [0.5, 1.0, 1.5]
    np.testing.assert_allclose(t.instability, [[0.2, 0.5, 0.6], [0.02, 0.07, 0.2]])
    assert t.n_windows.tolist() == [[2, 1, 1], [1, 1, 1]] and t.provenance["source"] == "test"
    with pytest.raises(CostmapError, match=r"\[\('dirt', 1.0\), \('dirt', 1.5\), \('grass', 0.5\)"):
        table_from_labels(names, speed, label, [0.5, 1.0, 1.5], min_count=2)
    with pytest.raises(CostmapError, match=r"\[\('grass', 1.5\)\]"):
        table_from_labels(names[:-1], speed[:-1], label[:-1], [0.5, 1.0, 1.5])
    with pytest.raises(CostmapError, match="lie in"):
        table_from_labels(names, speed, label * 3, [0.5, 1.0, 1.5])


def test_table_from_windows_averages_predictions_and_round_trips(tmp_path):
    w = {
        (c, v): np.full((4, 8, 200), lvl * v, np.float32)
        for c, lvl in (("grass", 0.1), ("dirt", 0.3))
        for v in (0.5, 1.0)
    }
    t = table_from_windows(w, _FakeEstimator(), data="synthetic")
    np.testing.assert_allclose(t.instability, [[0.05, 0.1], [0.15, 0.3]], atol=1e-6)
    assert t.n_windows.tolist() == [[4, 4], [4, 4]] and t.provenance["data"] == "synthetic"
    t.save(tmp_path / "t.json")
    back = InstabilityTable.load(tmp_path / "t.json")
    np.testing.assert_allclose(back.instability, t.instability)
    assert json.loads((tmp_path / "t.json").read_text())["format"] == "stability_nav.instability_table/1"
    del w[("dirt", 1.0)]
    with pytest.raises(CostmapError, match="missing \\[\\('dirt', 1.0\\)\\]"):
        table_from_windows(w, _FakeEstimator())


def test_layered_observed_cells_override_the_prior_level_by_level():
    from stability_nav.planners.costmap import layered

    prior = StabilityCostmap([0.5, 1.0, 1.5], np.full((3, 10, 20), 0.2, np.float32), 0.1, (0.0, 0.0), "odom")
    prior.instability[:, :, 15:] = np.nan  # never sensed
    obs = np.full((2, 2, 4), np.nan, np.float32)  # 0.2 m cells over x 0.5..1.3 m, y 0..0.4 m
    obs[0, 0, 0] = 0.9  # x 0.5..0.7, y 0..0.2 at 0.5 m/s
    obs[1, 1, 3] = 0.7  # x 1.1..1.3, y 0.2..0.4 at 1.5 m/s
    observed = StabilityCostmap([0.5, 1.5], obs, 0.2, (0.5, 0.0), "map", {"source": "path_labels"})
    out = layered(prior, observed)
    assert out.shape == prior.shape and out.speeds_mps.tolist() == [0.5, 1.0, 1.5] and out.frame_id == "odom"
    expected = prior.instability.copy()
    expected[0, 0:2, 5:7] = 0.9  # prior cells whose centres lie in the observed cell
    expected[2, 2:4, 11:13] = 0.7
    np.testing.assert_array_equal(out.instability, expected)  # the rest, unknown cells included, is the prior
    assert out.provenance["observed_cells_per_level"] == {"0.5": 4, "1.5": 4}
    assert out.provenance["prior"] == {} and out.provenance["observed"]["source"] == "path_labels"
    # an observed value over a never-sensed prior cell fills it
    obs2 = StabilityCostmap([1.0], np.full((1, 1, 1), 0.4, np.float32), 0.5, (1.5, 0.0))
    assert np.all(layered(prior, obs2).instability[1, 0:5, 15:20] == np.float32(0.4))


def test_layered_refuses_levels_the_prior_lacks():
    from stability_nav.planners.costmap import layered

    prior = StabilityCostmap([0.5, 1.0], np.zeros((2, 4, 4), np.float32), 0.1)
    observed = StabilityCostmap([0.8], np.zeros((1, 4, 4), np.float32), 0.1)
    with pytest.raises(CostmapError, match=r"levels \[0.8\] m/s .* --speed-levels 0.5,1"):
        layered(prior, observed)


def test_unknown_policies_are_checked_and_fill_values_read_from_text():
    from stability_nav.planners.costmap import check_unknown_policy

    assert check_unknown_policy("optimistic") == "optimistic" and check_unknown_policy("0.25") == 0.25
    assert check_unknown_policy(1) == 1
    for bad in ("hopeful", "1.5", "nan", -0.1):
        with pytest.raises(CostmapError, match="Unknown-cell"):
            check_unknown_policy(bad)
