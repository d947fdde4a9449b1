"""Bad input on plan, costmap build, label-path, rl train, rl evaluate and the Python API: corrupt npz files,
sizes beyond the memory budget, values outside the robot's and the generator's range, incompatible run folders.

Every CLI case asserts a non-zero exit and exactly one ``ERROR:`` line naming the problem, without a traceback;
every API case the documented exception and message. Inputs are small files made once per module.
"""

from __future__ import annotations

import json
import re
import shutil
import zipfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from stability_nav.app.cli import main
from stability_nav.errors import ConfigError, DatasetError, ModelError
from stability_nav.io.npz import Field, load_npz
from stability_nav.limits import MEMORY_BUDGET_BYTES, check_allocation, check_seed, format_bytes

SCHEMA = {"resolution": Field("number", "scalar"), "values": Field("number", (None, None))}


def _costmap_arrays(**over) -> dict:
    arrays = {
        "resolution": np.float64(1.0),
        "origin": np.zeros(2),
        "speeds": np.array([0.5, 1.0]),
        "instability": np.full((2, 10, 10), 0.1, np.float32),
        "frame_id": np.array("map"),
    }
    return {**arrays, **over}


def _huge_header(path: Path, key: str = "instability") -> Path:
    """An npz whose ``key`` member declares a 40 GB float32 array but holds a few bytes."""
    arrays = _costmap_arrays()
    np.savez(path, **{k: v for k, v in arrays.items() if k != key})
    header = {"descr": "<f4", "fortran_order": False, "shape": (2, 100_000, 50_000)}
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    with zipfile.ZipFile(path, "a") as zf:
        zf.writestr(f"{key}.npy", buf.getvalue() + b"\0" * 64)
    return path


def _flip_data_byte(src: Path, dst: Path) -> Path:
    """A copy of an uncompressed npz with one byte of array data changed (the zip's CRC-32 no longer matches)."""
    raw = bytearray(src.read_bytes())
    with zipfile.ZipFile(src) as zf:
        info = zf.getinfo("instability.npy")
    at = info.header_offset + 30 + len(info.filename) + len(info.extra) + 200
    raw[at] ^= 0xFF
    dst.write_bytes(bytes(raw))
    return dst


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> SimpleNamespace:
    d = tmp_path_factory.mktemp("bad_inputs")
    np.savez(d / "good.npz", **_costmap_arrays())
    good = (d / "good.npz").read_bytes()
    (d / "truncated.npz").write_bytes(good[: len(good) // 2])
    np.savez(d / "strres.npz", **_costmap_arrays(resolution=np.array("abc")))
    np.savez(d / "emptyres.npz", **_costmap_arrays(resolution=np.array([])))
    np.savez(d / "fast.npz", **_costmap_arrays(speeds=np.array([0.5, 1.0, 1e6]), instability=np.zeros((3, 10, 10))))
    (d / "folder.npz").mkdir()
    run = d / "run"
    run.mkdir()
    policies = Path(__file__).resolve().parents[2] / "rl" / "policies"
    shutil.copy(policies / "ppo_rough_terrain_nav.zip", run / "policy.zip")
    cfg = json.loads((policies / "ppo_rough_terrain_nav.json").read_text())
    (run / "config.json").write_text(json.dumps(cfg))

    def variant(name: str, config: str | None = None, policy: bytes | None = None) -> Path:
        v = d / name
        shutil.copytree(run, v)
        if config is not None:
            (v / "config.json").write_text(config)
        if policy is not None:
            (v / "policy.zip").write_bytes(policy)
        return v

    zip_bytes = (run / "policy.zip").read_bytes()
    return SimpleNamespace(
        dir=d,
        good=d / "good.npz",
        truncated=d / "truncated.npz",
        crc=_flip_data_byte(d / "good.npz", d / "crc.npz"),
        strres=d / "strres.npz",
        emptyres=d / "emptyres.npz",
        huge=_huge_header(d / "huge.npz"),
        fast=d / "fast.npz",
        folder=d / "folder.npz",
        run=run,
        run_not_json=variant("run_not_json", config="{not json"),
        run_no_size=variant("run_no_size", config=json.dumps({k: v for k, v in cfg.items() if k != "map_size_m"})),
        run_layout=variant("run_layout", config=json.dumps({**cfg, "env_kwargs": {"patch_cells": 4}})),
        run_truncated=variant("run_truncated", policy=zip_bytes[: len(zip_bytes) // 3]),
        run_text=variant("run_text", policy=b"this is not a policy\n"),
    )


# ----------------------------------------------------------------------------- load_npz and the size check


def test_load_npz_gives_what_numpy_gives_for_a_good_file(files):
    data = load_npz(files.good, {"resolution": Field("number", "scalar")}, "cost map")
    with np.load(files.good, allow_pickle=False) as z:
        assert sorted(data) == sorted(z.files)
        for k in z.files:
            np.testing.assert_array_equal(data[k], z[k])
            assert data[k].dtype == z[k].dtype and data[k].shape == z[k].shape


@pytest.mark.parametrize(
    ("name", "schema", "pattern"),
    [
        ("truncated", {}, r"corrupt or not an .npz archive"),
        ("crc", {}, r"member 'instability' is corrupt \(Bad CRC-32"),
        ("huge", {}, r"declares arrays that would need about 40 GB of memory, above the 4 GB budget"),
        ("strres", SCHEMA | {"values": Field(required=False)}, r"'resolution' is of dtype <U3, expected numbers"),
        ("emptyres", SCHEMA | {"values": Field(required=False)}, r"'resolution' holds 0 values .* one value"),
        ("good", SCHEMA, r"lacks \['values'\]"),
        ("folder", {}, r"is a folder, not a thing file"),
    ],
)
def test_load_npz_refuses_with_the_file_and_the_problem(files, name, schema, pattern):
    with pytest.raises(ConfigError, match=pattern) as info:
        load_npz(getattr(files, name), schema, "thing", fix="make it again")
    msg = str(info.value)
    assert "\n" not in msg and str(getattr(files, name)) in msg


def test_load_npz_never_unpickles(tmp_path):
    np.savez(tmp_path / "obj.npz", a=np.array([{"x": 1}], dtype=object))
    with pytest.raises(ConfigError, match=r"member 'a' holds Python objects"):
        load_npz(tmp_path / "obj.npz", {})


def test_load_npz_refuses_a_header_larger_than_its_data_before_allocating(tmp_path):
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": (1000,)})
    with zipfile.ZipFile(tmp_path / "short.npz", "w") as zf:
        zf.writestr("a.npy", buf.getvalue() + b"\0" * 80)
    with pytest.raises(ConfigError, match=r"declares \(1000,\) float64 \(8000 bytes\) but holds 80 bytes"):
        load_npz(tmp_path / "short.npz", {})


def test_check_allocation_names_the_estimate_the_budget_and_the_fix():
    check_allocation("A small thing", MEMORY_BUDGET_BYTES, "unused")
    expected = r"^A grid would need about 466 TB of memory, above the 4 GB budget; use x\.$"
    with pytest.raises(ConfigError, match=expected):
        check_allocation("A grid", 466e12, "use x")
    with pytest.raises(ConfigError):
        check_allocation("A NaN estimate", float("nan"), "fix")
    assert format_bytes(512) == "512 B" and format_bytes(4e9) == "4 GB"


@pytest.mark.parametrize("seed", [1.5, -1, 2**63, True, "3"])
def test_check_seed_refuses_floats_negatives_and_huge_seeds_with_the_range(seed):
    with pytest.raises(ConfigError, match=r"\[0, 4294967295\]"):
        check_seed("seed", seed)


# ----------------------------------------------------------------------------- the commands


def _plan(costmap, *extra, start="2,2", goal="8,8"):
    return ["plan", "--costmap", str(costmap), "--start", start, "--goal", goal, *extra]


CLI_CASES = [
    ("plan-truncated", lambda f: _plan(f.truncated), r"corrupt or not an .npz archive"),
    ("plan-crc", lambda f: _plan(f.crc), r"Bad CRC-32"),
    ("plan-string-resolution", lambda f: _plan(f.strres), r"'resolution' is of dtype <U3"),
    ("plan-empty-resolution", lambda f: _plan(f.emptyres), r"'resolution' holds 0 values"),
    ("plan-folder", lambda f: _plan(f.folder), r"is a folder, not a cost map file"),
    ("plan-huge-header", lambda f: _plan(f.huge), r"would need about 40 GB of memory, above the 4 GB budget"),
    ("plan-speed-above-robot", lambda f: _plan(f.fast), r"speed levels \[1000000.0\] m/s exceed the robot's top"),
    ("plan-time-limit", lambda f: _plan(f.good, "--time-limit", "1e9"), r"--time-limit = 10{9}\.0.*\[1e-06, 3600\]"),
    ("plan-start-is-goal", lambda f: _plan(f.good, start="5,5", goal="5,5"), r"Start and goal are the same point"),
    (
        "costmap-build-huge-map",
        lambda f: ["costmap", "build", "--random-map", "0", "--size", "2000", "--resolution", "0.1"],
        r"20000 x 20000 terrain map .* would need about 40 GB",
    ),
    (
        "costmap-build-huge-seed",
        lambda f: ["costmap", "build", "--random-map", "1180591620717411303424"],
        r"--random-map = 1180591620717411303424 is out of range \[0, 4294967295\]",
    ),
    (
        "label-path-footprint",
        lambda f: ["label-path", str(f.dir / "none.bag"), "--footprint", "1e6,1e6"],
        r"1e\+06 x 1e\+06 m footprint .* PB of memory, above the 4 GB budget; use a coarser --resolution",
    ),
    (
        "label-path-resolution",
        lambda f: ["label-path", str(f.dir / "none.bag"), "--resolution", "1e-4"],
        r"at 0.0001 m cells .* GB of memory, above the 4 GB budget",
    ),
    ("rl-train-map-size", lambda f: ["rl", "train", "--map-size", "1000"], r"terrain map \(1000 m at 0.1 m cells\)"),
    (
        "rl-train-limit-and-weight",
        lambda f: ["rl", "train", "--cost-limit", "5", "--cost-weight", "1"],
        r"--cost-limit and --cost-weight exclude each other",
    ),
    (
        "rl-train-negative-limit",
        lambda f: ["rl", "train", "--cost-limit", "-1"],
        r"--cost-limit must be finite and >= 0",
    ),
    (
        "rl-train-terrain-obs",
        lambda f: ["rl", "train", "--terrain-obs", "lidar"],
        r"--terrain-obs must be one of oracle, sensed, got 'lidar'",
    ),
    ("rl-train-algo", lambda f: ["rl", "train", "--algo", "td3"], r"--algo must be one of ppo, sac, got 'td3'"),
    (
        "rl-train-constraint",
        lambda f: ["rl", "train", "--cost-limit", "0.1", "--constraint", "per_step"],
        r"--constraint must be one of episode_sum, step_mean, got 'per_step'",
    ),
    (
        "rl-train-sde-sample-freq",
        lambda f: ["rl", "train", "--sde-sample-freq", "0"],
        r"--sde-sample-freq must be -1 or a whole number >= 1, got 0",
    ),
    (
        "rl-train-constraint-without-limit",
        lambda f: ["rl", "train", "--constraint", "step_mean"],
        r"--constraint step_mean says what --cost-limit bounds; pass --cost-limit too",
    ),
    (
        "rl-train-sac-limit",
        lambda f: ["rl", "train", "--algo", "sac", "--cost-limit", "5"],
        r"--cost-limit trains PPO-Lagrangian, which has no SAC counterpart",
    ),
    ("rl-evaluate-not-json", lambda f: ["rl", "evaluate", str(f.run_not_json)], r"config.json' is not JSON"),
    ("rl-evaluate-no-key", lambda f: ["rl", "evaluate", str(f.run_no_size)], r"lacks \['map_size_m'\]"),
    ("rl-evaluate-layout", lambda f: ["rl", "evaluate", str(f.run_layout)], r"observations of 150 values .* gives 54"),
    ("rl-evaluate-truncated", lambda f: ["rl", "evaluate", str(f.run_truncated)], r"not an SB3 policy zip"),
    ("rl-evaluate-text", lambda f: ["rl", "evaluate", str(f.run_text)], r"not an SB3 policy zip"),
    ("rl-evaluate-no-seeds", lambda f: ["rl", "evaluate", str(f.run), "--map-seeds", ""], r"--map-seeds is empty"),
]


@pytest.mark.parametrize(("make", "pattern"), [c[1:] for c in CLI_CASES], ids=[c[0] for c in CLI_CASES])
def test_cli_refuses_bad_input_in_one_line(files, tmp_path, capsys, make, pattern):
    args = make(files)
    out = ["--out", str(tmp_path / ("o.npz" if args[:2] == ["costmap", "build"] else "o"))]
    if args[0] == "rl" and args[1] == "evaluate":
        out = []
    code = main([*args, *out])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code != 0, err
    assert len(lines) == 1 and lines[0].startswith("ERROR: "), err
    assert "Traceback" not in err
    assert re.search(pattern, lines[0]), lines[0]
    assert not (tmp_path / "o").exists() and not (tmp_path / "o.npz").exists()


# ----------------------------------------------------------------------------- the Python API


def test_costmap_load_and_the_env_refuse_a_corrupt_npz(files):
    from stability_nav.envs.nav_env import RoughTerrainNavEnv
    from stability_nav.errors import CostmapError
    from stability_nav.planners.costmap import StabilityCostmap

    with pytest.raises(CostmapError, match=r"corrupt or not an .npz archive"):
        StabilityCostmap.load(files.truncated)
    with pytest.raises(ConfigError, match=r"Terrain map file .* corrupt or not an .npz archive"):
        RoughTerrainNavEnv(terrain_map=files.truncated, estimator=None)


def test_costmap_load_of_a_good_file_gives_the_saved_arrays(files, tmp_path):
    from stability_nav.planners.costmap import StabilityCostmap

    cm = StabilityCostmap.from_array(np.random.default_rng(0).random((2, 5, 6)), [0.5, 1.0], 0.5, (1.0, -2.0))
    back = StabilityCostmap.load(cm.save(tmp_path / "c.npz"))
    np.testing.assert_array_equal(back.instability, cm.instability)
    np.testing.assert_array_equal(back.speeds_mps, cm.speeds_mps)
    assert (back.resolution_m, back.origin_m) == (cm.resolution_m, cm.origin_m)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"patch_cells": 100000}, r"patch_cells=100000 .* would need about 640 GB of memory"),
        ({"patch_cells": 2.5}, r"patch_cells = 2.5 is not a whole number"),
        ({"map_size_m": 1000}, r"terrain map \(1000 m at 0.1 m cells\) would need about 10 GB"),
        ({"map_seed": 1.5}, r"map_seed = 1.5 is not an integer seed; pass a whole number in \[0, 4294967295\]"),
        ({"map_seed": []}, r"map_seed is an empty sequence"),
    ],
)
def test_env_refuses_sizes_and_seeds_before_building(kwargs, pattern):
    from stability_nav.envs.nav_env import RoughTerrainNavEnv

    with pytest.raises(ConfigError, match=pattern):
        RoughTerrainNavEnv(estimator=None, **kwargs)


def test_env_refuses_complex_and_non_finite_actions():
    from stability_nav.envs.nav_env import RoughTerrainNavEnv

    env = RoughTerrainNavEnv(estimator=None, map_size_m=10.0)
    env.reset(seed=0)
    try:
        for action, pattern in (
            (np.array([0.5 + 1j, 0.0]), r"is complex"),
            (np.array([np.nan, 0.0]), r"must be finite"),
            (["a", "b"], r"not numbers"),
        ):
            with pytest.raises(ConfigError, match=pattern):
                env.step(action)
        env.step(np.array([5.0, -5.0]))  # real actions outside [-1, 1] are clipped, as documented
        assert env.observation_structure and env._last_action.tolist() == [1.0, -1.0]
    finally:
        env.close()


def test_path_label_dataset_checks_columns_patch_size_and_takes_a_grid_path(tmp_path):
    from stability_nav.estimator.path_dataset import PathLabelDataset
    from stability_nav.grid import Grid

    n = 4
    cols = {"x": np.arange(n, dtype=float), "y": np.zeros(n), "heading": np.zeros(n), "speed": np.ones(n)}
    cols |= {"t_ns": np.arange(n, dtype=np.int64), "instability": np.full(n, 0.2)}
    grid = Grid(1.0, (-1.0, -1.0), {"instability_mean": np.zeros((4, 6)), "count": np.ones((4, 6))})
    path = grid.save(tmp_path / "grid.npz")
    with pytest.raises(DatasetError, match=r"lack \['x'\]"):
        PathLabelDataset({k: v for k, v in cols.items() if k != "x"})
    with pytest.raises(ConfigError, match=r"patch_cells=100000 .* would need about"):
        PathLabelDataset(cols, mode="patches", grid=grid, patch_cells=100000)
    ds = PathLabelDataset(cols, mode="patches", grid=path, patch_cells=3)
    ref = PathLabelDataset(cols, mode="patches", grid=grid, patch_cells=3)
    assert len(ds) == n and np.array_equal(ds[1][0].numpy(), ref[1][0].numpy(), equal_nan=True)
    with pytest.raises(ConfigError, match=r"Grid file .* does not exist"):
        PathLabelDataset(cols, mode="patches", grid=tmp_path / "missing.npz")


def test_load_run_names_what_does_not_fit(files):
    from stability_nav.rl.evaluation import evaluate_policy, load_run

    policy, cfg = load_run(files.run)
    assert policy.model.observation_space.shape == (150,) and cfg["map_size_m"] == 15.0
    for run, error, pattern in (
        (files.run_not_json, ConfigError, r"is not JSON"),
        (files.run_no_size, ConfigError, r"lacks \['map_size_m'\]"),
        (files.run_layout, ModelError, r"observations of 150 values"),
        (files.run_truncated, ModelError, r"not an SB3 policy zip"),
        (files.run_text, ModelError, r"not an SB3 policy zip"),
    ):
        with pytest.raises(error, match=pattern):
            load_run(run)
    with pytest.raises(ConfigError, match=r"map_seeds is empty"):
        evaluate_policy(files.run, map_seeds=())
