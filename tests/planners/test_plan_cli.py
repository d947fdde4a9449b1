"""The plan and costmap build commands, through a typer app that registers them."""

from __future__ import annotations

import json

import pytest
import typer
from conftest import block_costmap

from stability_nav.app.cli.plan import register
from stability_nav.errors import OutputExistsError


def _app():
    app = typer.Typer(pretty_exceptions_enable=False)

    @app.callback()
    def _root() -> None:
        pass

    register(app)
    return app


def _run(*args):
    return _app()(args=[str(a) for a in args], prog_name="stability-nav", standalone_mode=False)


def test_plan_writes_plan_json_exports_and_figure_and_refuses_to_overwrite(tmp_path):
    block_costmap().save(tmp_path / "cm.npz")
    out = tmp_path / "out"
    args = ["plan", "--costmap", tmp_path / "cm.npz", "--start", "2,10", "--goal", "18,10,0", "--out", out]
    _run(*args, "--time-limit", "0.5", "--extra-time", "30")
    d = json.loads((out / "plan.json").read_text())
    assert d["solved"] is True and d["planner"] == "bitstar"
    assert {"waypoints", "time_s", "length_m", "instability_integral"} <= set(d)
    assert all(len(row) == 4 for row in d["waypoints"]) and d["waypoints"][-1][:3] == [18.0, 10.0, 0.0]
    for name in ("nav2_costmap.yaml", "nav2_costmap.pgm", "speed_mask.yaml", "speed_mask.pgm", "plan.png"):
        assert (out / name).is_file()
    with pytest.raises(OutputExistsError, match="--overwrite"):
        _run(*args)
    _run(*args, "--time-limit", "0.3", "--extra-time", "30", "--overwrite")


def test_costmap_build_from_a_generated_map_then_plan(tmp_path):
    out = tmp_path / "cm.npz"
    _run("costmap", "build", "--random-map", "4", "--size", "12", "--resolution", "0.2", "--out", out)
    assert out.is_file() and (tmp_path / "cm_terrain.npz").is_file() and (tmp_path / "cm_terrain.png").is_file()
    with pytest.raises(OutputExistsError):
        _run("costmap", "build", "--random-map", "4", "--out", out)
    from stability_nav.maps import TerrainMap

    m = TerrainMap.load(tmp_path / "cm_terrain.npz")
    start, goal = f"{m.start[0]},{m.start[1]}", f"{m.goal[0]},{m.goal[1]}"
    _run("plan", "--costmap", out, "--start", start, "--goal", goal, "--out", tmp_path / "p", "--time-limit", "0.4",
         "--extra-time", "30")
    assert json.loads((tmp_path / "p" / "plan.json").read_text())["solved"] is True
