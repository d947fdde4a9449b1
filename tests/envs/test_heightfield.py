from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from stability_nav.envs.heightfield import generate_heightfield, iso8608_profile_psd, profile_psd
from stability_nav.errors import ConfigError
from stability_nav.terrain import TERRAIN_CLASSES, TERRAIN_NAMES, TerrainSpec, load_terrain

RANGES = {"x_range_m": (-2.0, 14.0), "y_range_m": (-3.0, 3.0)}


@pytest.mark.parametrize("name", ["pavement", "grass", "dirt"])
def test_profile_psd_matches_iso8608_class(name):
    spec = TERRAIN_CLASSES[name]
    hf = generate_heightfield(spec, np.random.default_rng(1), **RANGES)
    n, g = profile_psd(hf.heights_m, hf.cell_m)
    band = (n > 0.3) & (n < 0.5 * spec.roughness_max_cpm)
    ratio = np.median(g[band] / iso8608_profile_psd(n[band], spec.roughness_gd0_m3, spec.waviness))
    assert 0.7 < ratio < 1.4


@pytest.mark.parametrize("max_cpm", [2.83, 1000.0])
def test_roughness_stops_at_its_upper_spatial_frequency(max_cpm):
    """Default: ISO 8608's fit range (nothing shorter than 0.35 m); 1000 keeps the grid's whole band."""
    spec = dataclasses.replace(TERRAIN_CLASSES["dirt"], roughness_max_cpm=max_cpm)
    assert TERRAIN_CLASSES["dirt"].roughness_max_cpm == 2.83
    hf = generate_heightfield(spec, np.random.default_rng(1), **RANGES)
    n, g = profile_psd(hf.heights_m, hf.cell_m)
    iso = iso8608_profile_psd(n[1:], spec.roughness_gd0_m3, spec.waviness)
    below = np.median((g[1:] / iso)[(n[1:] > 0.3) & (n[1:] < 1.4)])
    above = np.median((g[1:] / iso)[(n[1:] > 4.0) & (n[1:] < 8.0)])
    assert 0.7 < below < 1.4
    if max_cpm < 4:
        assert above < 1e-3  # no content between 4 and 8 cycles/m (0.125-0.25 m wavelengths)
    else:
        assert 0.5 < above < 2.0


def test_roughness_limit_is_validated():
    with pytest.raises(ConfigError, match="roughness_max_cpm"):
        TerrainSpec(name="x", roughness_gd0_m3=1e-4, roughness_max_cpm=0.0)


def test_cells_resolve_rocks_and_rocks_raise_the_surface():
    spec = TERRAIN_CLASSES["dirt_rocks"]
    assert spec.cell_size_m <= 0.05
    rocky = generate_heightfield(spec, np.random.default_rng(2), **RANGES)
    plain = generate_heightfield(TERRAIN_CLASSES["dirt"], np.random.default_rng(2), **RANGES)
    bump = rocky.heights_m - plain.heights_m
    assert bump.max() > 0.05  # at least one stone several cm high
    assert np.mean(bump > 0.01) > 0.01


def test_same_seed_same_surface_and_start_pad_level():
    spec = TERRAIN_CLASSES["dirt_rocks"]
    a = generate_heightfield(spec, np.random.default_rng(3), **RANGES)
    b = generate_heightfield(spec, np.random.default_rng(3), **RANGES)
    c = generate_heightfield(spec, np.random.default_rng(4), **RANGES)
    assert np.array_equal(a.heights_m, b.heights_m)
    assert not np.array_equal(a.heights_m, c.heights_m)
    assert abs(float(a.height_at(np.array([0.0]), np.array([0.0]))[0])) < 1e-6


def test_unknown_terrain_lists_valid_classes():
    with pytest.raises(ConfigError, match="valid classes are pavement, grass, dirt, dirt_rocks"):
        load_terrain("mud")
    assert TERRAIN_NAMES == ("pavement", "grass", "dirt", "dirt_rocks")


def test_user_terrain_from_yaml_and_toml(tmp_path):
    y = tmp_path / "gravel.yaml"
    y.write_text("name: gravel\niso_class: D\nfriction: 0.55\nrocks:\n  density_per_m2: 0.5\n")
    spec = load_terrain(y)
    assert (
        spec == TerrainSpec(name="gravel", roughness_gd0_m3=1024e-6, friction=0.55, rocks=spec.rocks)
        and spec.rocks.density_per_m2 == 0.5
    )
    t = tmp_path / "wet.toml"
    t.write_text('name = "wet"\nroughness_gd0_m3 = 2e-4\nsolref_timeconst_s = 0.04\n')
    assert load_terrain(t).solref_timeconst_s == 0.04


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("name: x\n  bad: [", "malformed"),
        ("name: x\nroughness_gd0_m3: 1e-4\nfrictionn: 0.3\n", "unknown keys"),
        ("name: x\nroughness_gd0_m3: 1e-4\nfriction: -1\n", "friction must lie"),
        ("friction: 0.3\n", "needs 'name'"),
        ("name: x\nroughness_gd0_m3: 1e-4\nslabs:\n  length: 1.5\n", "'slabs' has unknown keys"),
        ("name: x\nroughness_gd0_m3: 1e-4\nslabs: 1.5\n", "'slabs' must be a mapping"),
        ("name: x\nroughness_gd0_m3: 1e-4\nslabs:\n  length_m: 1.5\n  fault_m: 0.5\n", "slabs.fault_m must lie"),
    ],
)
def test_malformed_terrain_file(tmp_path, text, match):
    p = tmp_path / "t.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_terrain(p)


def test_documented_example_terrain_file_loads():

    spec = load_terrain(Path(__file__).resolve().parents[2] / "experiments" / "terrains" / "gravel.yaml")
    assert spec.name == "gravel" and spec.roughness_gd0_m3 == 1024e-6 and spec.rocks.height_range_m == (0.02, 0.06)


def test_a_field_beyond_the_memory_budget_is_refused_up_front_with_the_estimate():
    with pytest.raises(ConfigError, match=r"heightfield .* would need about .* of memory"):
        generate_heightfield(
            TERRAIN_CLASSES["dirt"], np.random.default_rng(0), x_range_m=(-2.0, 1e9), y_range_m=(-3.0, 3.0)
        )


def test_slab_joints_step_the_surface_by_at_most_the_fault():
    import dataclasses

    from stability_nav.terrain import SlabSpec

    flat = TerrainSpec(name="flat", roughness_gd0_m3=0.0)
    slabs = dataclasses.replace(flat, slabs=SlabSpec(length_m=1.5, fault_m=0.006))
    hf = generate_heightfield(slabs, np.random.default_rng(5), **RANGES)
    away = hf.heights_m[:, hf.heights_m.shape[1] // 2 :]  # beyond the start pad's ramp
    steps = np.abs(np.diff(away, axis=1))
    assert 0.003 < steps.max() <= 0.006 + 1e-7  # joints step the surface, never by more than the fault
    assert np.mean(steps > 1e-6) < 0.1  # and only at joints: a slab is flat (30 cells of 5 cm per 1.5 m)
    assert len(np.unique(np.round(away[away.shape[0] // 2], 7))) >= 4  # a row crosses several slabs
    assert not generate_heightfield(flat, np.random.default_rng(5), **RANGES).heights_m.any()
    t = TerrainSpec.from_dict({"name": "walk", "iso_class": "B", "slabs": {"length_m": 1.5, "fault_m": 0.004}})
    assert t.slabs == SlabSpec(1.5, 0.004) and TerrainSpec.from_dict(t.to_dict()) == t


def test_potholes_cut_bowls_of_their_depth_and_size_away_from_the_start_pad():
    from stability_nav.terrain import PotholeSpec

    flat = TerrainSpec(name="flat", roughness_gd0_m3=0.0)
    holes = PotholeSpec(density_per_m2=0.3, depth_range_m=(0.02, 0.04), diameter_range_m=(0.2, 0.5))
    hf = generate_heightfield(dataclasses.replace(flat, potholes=holes), np.random.default_rng(3), **RANGES)
    h = hf.heights_m
    assert h.max() == 0.0 and -0.04 - 1e-6 <= h.min() < -0.03  # pits only, as deep as the deepest drawn
    xs = hf.x0_m + np.arange(h.shape[1]) * hf.cell_m
    ys = hf.y0_m + np.arange(h.shape[0]) * hf.cell_m
    on_pad = np.hypot(xs[None, :], ys[:, None]) <= 0.8
    assert not h[on_pad].any()  # the start pad stays level
    pitted = np.mean(h < 0)  # 0.3 per m^2 of 0.2-0.5 m bowls: about 3 % of the surface
    assert 0.01 < pitted < 0.08


def test_a_terrain_without_potholes_serialises_as_before_the_part_existed():
    from stability_nav.terrain import PotholeSpec

    example = load_terrain(Path(__file__).resolve().parents[2] / "experiments" / "terrains" / "pavement_potholes.yaml")
    assert example.potholes == PotholeSpec(0.05, (0.025, 0.05), (0.2, 0.75))

    assert TERRAIN_CLASSES["pavement"].to_dict()["potholes"]["density_per_m2"] == 0.03  # the class has them
    pavement = dataclasses.replace(TERRAIN_CLASSES["pavement"], potholes=PotholeSpec())  # density 0: none
    assert "potholes" not in pavement.to_dict()  # so bags recorded before the part keep their metadata
    pitted = dataclasses.replace(pavement, potholes=PotholeSpec(density_per_m2=0.05))
    assert pitted.to_dict()["potholes"]["density_per_m2"] == 0.05
    for t in (pavement, pitted):
        assert TerrainSpec.from_dict(t.to_dict()) == t


@pytest.mark.parametrize(
    ("potholes", "match"),
    [
        ({"depth_range_m": [0.05, 0.01]}, "potholes.depth_range_m must be"),
        ({"depth_range_m": [0.01]}, "potholes.depth_range_m must be"),
        ({"diameter_range_m": [0.01, 0.2]}, "potholes.diameter_range_m must be"),
        ({"density_per_m2": -1}, "potholes.density_per_m2 must be >= 0"),
        ({"width": 1}, "'potholes' has unknown keys"),
    ],
)
def test_malformed_potholes_name_the_key(potholes, match):
    with pytest.raises(ConfigError, match=match):
        TerrainSpec.from_dict({"name": "lot", "iso_class": "B", "potholes": potholes})


def test_the_potholed_pavement_files_load_the_pavement_class_and_change_only_what_they_say():
    from stability_nav.terrain import PotholeSpec

    root = Path(__file__).resolve().parents[2] / "experiments"
    pavement = TERRAIN_CLASSES["pavement"]
    assert pavement.potholes == PotholeSpec(0.03, (0.025, 0.05), (0.2, 0.75))  # the default world's pavement
    denser = load_terrain(root / "terrains" / "pavement_potholes.yaml")
    expected = dataclasses.replace(
        pavement,
        name="pavement_potholes",
        potholes=dataclasses.replace(pavement.potholes, density_per_m2=0.05),
        description="Worn asphalt with medium-severity potholes, one per 20 m^2.",
    )
    assert denser == expected
    grass_b = TerrainSpec.from_dict({"base": "grass", "name": "grass_b", "iso_class": "B"})
    assert grass_b.roughness_gd0_m3 == TERRAIN_CLASSES["pavement"].roughness_gd0_m3
    assert grass_b.friction == TERRAIN_CLASSES["grass"].friction
    with pytest.raises(ConfigError, match="base 'gravel' is not a terrain class"):
        TerrainSpec.from_dict({"base": "gravel", "name": "g"})
    with pytest.raises(ConfigError, match="'potholes' has unknown keys"):
        TerrainSpec.from_dict({"base": "pavement", "potholes": {"width": 1}})
