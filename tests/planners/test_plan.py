"""plan(): detours, untraversable cells, unreachable goals, bad requests, velocity profile."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import block_costmap

from stability_nav.errors import PlanningError
from stability_nav.planners.field import CostField
from stability_nav.planners.plan import PlannerConfig, plan, velocity_profile

FAST = PlannerConfig(time_limit_s=0.6, extra_time_s=30.0, simplify_time_s=0.2)  # extra: a loaded CI machine


def _in_block(xy):
    return (xy[:, 0] > 8.0) & (xy[:, 0] < 12.0) & (xy[:, 1] > 4.0) & (xy[:, 1] < 16.0)


def test_path_takes_the_cheaper_detour_around_a_slow_block(block):
    res = plan(block, (2.0, 10.0), (18.0, 10.0), 0.3, FAST)
    assert res.solved, res.status
    cf = CostField.from_costmap(block, 0.3)
    straight = cf.segment_cost(2.0, 10.0, 18.0, 10.0)
    assert res.cost < straight
    assert res.time_at_limit_s < 12 / 1.5 + 4 / 0.5  # faster than straight through the block at 0.5 m/s
    xy = res.waypoints[:, :2]
    # Around the block, not through it: a time-limited BIT* on a loaded machine may still clip a corner of it
    # (a path through its middle spends 4 m inside).
    assert np.abs(xy[:, 1] - 10.0).max() > 5.5
    seg = np.diff(xy, axis=0)
    inside = _in_block(xy[:-1] + seg / 2)
    assert np.linalg.norm(seg, axis=1)[inside].sum() < 1.0
    np.testing.assert_allclose(res.waypoints[0, :2], [2.0, 10.0])
    np.testing.assert_allclose(res.waypoints[-1, :2], [18.0, 10.0])
    assert res.length_m > 16.0 and res.planner == "bitstar"


def test_path_never_crosses_untraversable_cells():
    cm = block_costmap(block_r=(1.0, 1.0, 1.0), wall=True)
    res = plan(cm, (2.0, 2.0), (18.0, 2.0), 0.3, FAST)
    assert res.solved, res.status
    cf = CostField.from_costmap(cm, 0.3)
    xy = res.waypoints[:, :2]
    assert all(cf.segment_valid(*xy[i], *xy[i + 1]) for i in range(len(xy) - 1))
    assert xy[:, 1].max() > 16.0  # around the block, over the top
    assert np.all(res.waypoints[:, 3] > 0)


def test_unreachable_goal_is_not_solved_and_not_an_exception():
    cm = block_costmap(block_r=(1.0, 1.0, 1.0), wall=True, gap=False)
    res = plan(cm, (2.0, 2.0), (18.0, 2.0), 0.3, FAST)
    assert not res.solved and "unreachable" in res.status
    d = res.to_json_dict()
    assert d["solved"] is False and d["waypoints"] == [] and d["time_s"] is None


@pytest.mark.parametrize(
    ("start", "goal", "thr", "match"),
    [
        ((-1.0, 10.0), (18.0, 10.0), 0.3, "Start .* outside the cost map"),
        ((2.0, 10.0), (10.0, 10.0), 0.1, "Goal .* untraversable cell \\(instability 0.200 at 0.5 m/s"),
        ((2.0, 10.0), (18.0, 10.0), 1.5, "threshold must lie in \\(0, 1\\]"),
        ((2.0, 10.0), (18.0, 10.0), 0.0, "threshold must lie in \\(0, 1\\]"),
        ((2.0,), (18.0, 10.0), 0.3, "Start must be 2 or 3"),
        ("2,x", (18.0, 10.0), 0.3, "Start must be x,y"),
    ],
)
def test_bad_requests_are_one_line_errors(block, start, goal, thr, match):
    with pytest.raises(PlanningError, match=match) as info:
        plan(block, start, goal, thr, FAST)
    assert "\n" not in str(info.value)


def test_bad_config():
    with pytest.raises(PlanningError, match="Unknown planner 'prm'"):
        PlannerConfig(planner="prm")
    assert PlannerConfig().planner == "bitstar"
    assert PlannerConfig(state_space="reeds_shepp").planner == "informed_rrtstar"
    assert isinstance(PlannerConfig(time_limit_s=2).time_limit_s, float)  # an int crashed OMPL's solve()
    with pytest.raises(PlanningError, match="time_limit_s"):
        PlannerConfig(time_limit_s=0)


def test_extra_time_searches_on_until_the_first_exact_solution(block):
    cfg = PlannerConfig(
        state_space="reeds_shepp", time_limit_s=1e-4, extra_time_s=60.0, simplify=False, waypoint_spacing_m=1.0
    )
    without = plan(block, (2.0, 18.0, 0.0), (18.0, 18.5, 0.0), 0.3, replace(cfg, extra_time_s=0.0))
    assert not without.solved  # 0.1 ms of Python-side motion costs cannot reach a goal 16 m away
    res = plan(block, (2.0, 18.0, 0.0), (18.0, 18.5, 0.0), 0.3, cfg)
    assert res.solved, res.status
    assert res.planning_time_s < 30.0  # stopped at the first exact solution, not at the end of the budget
    with pytest.raises(PlanningError, match="extra_time_s"):
        PlannerConfig(extra_time_s=-1.0)
    assert isinstance(PlannerConfig(extra_time_s=1).extra_time_s, float)


def test_velocity_profile_respects_limits_and_acceleration():
    lengths = np.array([0.5, 3.0, 0.2, 2.0, 0.1, 4.0])
    limits = np.array([1.5, 1.5, 0.5, 1.0, 1.5, 1.5])
    v, t = velocity_profile(lengths, limits, 1.0)
    assert v[0] == 0.0 and v[-1] == 0.0
    assert np.all(v[1:-1] <= np.minimum(limits[:-1], limits[1:]) + 1e-12)
    assert np.all(np.abs(np.diff(v**2)) <= 2 * 1.0 * lengths + 1e-9)
    assert np.all(t >= lengths / limits - 1e-12)
    # one long piece: accelerate to 1.5 over 1.125 m, cruise, brake
    v1, t1 = velocity_profile(np.array([10.0]), np.array([1.5]), 1.0)
    assert t1[0] == pytest.approx(1.5 + 1.5 + (10 - 2.25) / 1.5)


def test_profile_honours_each_waypoints_limit_when_a_slow_cell_starts_between_waypoints(block):
    """The block starts at x = 8 m, between waypoints 7.75 and 8.25 m: the profile is slow from 7.75 m on."""
    from stability_nav.planners.plan import result_from_path

    cf = CostField.from_costmap(block, 1.0)  # every level allowed: the block's limit is 1.5 m/s, r = 0.9
    cf05 = CostField.from_costmap(block, 0.3)  # only 0.5 m/s stays under 0.3 in the block
    cfg = PlannerConfig(waypoint_spacing_m=0.5)
    for field_ in (cf, cf05):
        res = result_from_path(np.array([[0.25, 10.0], [10.25, 10.0]]), field_, cfg)
        wp, v = res["waypoints"], res["velocity_mps"]
        assert np.all(v <= wp[:, 3] + 1e-9)
        assert np.all(np.abs(np.diff(v**2)) <= 2 * cfg.robot.max_linear_accel_mps2 * 0.5 + 1e-9)
        assert v[0] == 0.0 and v[-1] == 0.0
    slow = np.flatnonzero(res["waypoints"][:, 3] < 1.0)
    assert res["waypoints"][slow[0], 0] == pytest.approx(7.75)  # the waypoint before the block's edge
    assert res["time_s"] > 2.0 / 0.5  # 2.25 m at 0.5 m/s at least


def test_result_profile_and_reeds_shepp_space(block):
    # A loaded machine may end the 1.5 s budget with an approximate solution; the extra time searches on until exact.
    cfg = PlannerConfig(
        state_space="reeds_shepp", turning_radius_m=1.0, time_limit_s=1.5, extra_time_s=60.0, simplify=False
    )
    res = plan(block, (2.0, 18.0, 0.0), (18.0, 18.5, 0.0), 0.3, cfg)
    assert res.solved, res.status
    wp = res.waypoints
    assert wp.shape[1] == 4 and abs(wp[-1, 2]) < 0.05 and np.all(np.isfinite(wp))
    assert res.velocity_mps[0] == 0 and res.velocity_mps[-1] == pytest.approx(0, abs=1e-9)
    assert np.all(res.velocity_mps <= wp[:, 3] + 1e-9)
    assert res.time_s >= res.time_at_limit_s > 0 and math.isfinite(res.cost)
    assert res.callbacks["total_s"] > 0 and res.callbacks["calls"]["motionCost"] > 0


def test_process_exits_cleanly_without_binding_leak_reports(tmp_path):
    import subprocess
    import sys

    code = (
        "from conftest import block_costmap\n"
        "from stability_nav.planners.plan import PlannerConfig, plan\n"
        "cfg = PlannerConfig(time_limit_s=0.3, extra_time_s=30.0, simplify_time_s=0.1)\n"
        "r = plan(block_costmap(), (2, 10), (18, 10), 0.3, cfg)\n"
        "r2 = plan(block_costmap(), (2, 10, 0), (18, 10, 0), 0.3, "
        "PlannerConfig(state_space='reeds_shepp', time_limit_s=0.3))\n"
        "print('solved', r.solved)\n"
    )
    here = str(__import__("pathlib").Path(__file__).parent)
    # -X faulthandler: a crash (BIT*'s pruning crashed about 2 of 100 runs before it was switched off) prints the
    # Python stack of every thread into out.stderr, which the assertion shows.
    cmd = [sys.executable, "-X", "faulthandler", "-c", code]
    out = subprocess.run(cmd, cwd=here, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "solved True" in out.stdout
    assert "leaked" not in out.stderr


def test_bit_star_runs_without_graph_pruning(block):
    """Pruning crashes OMPL 2.0.1's BIT* now and then on R^2 (ompl/ompl#1317; SIGSEGV in publishSolution) and at
    once on Dubins spaces; unpruned it plans on all three spaces."""
    from stability_nav.planners.ompl_setup import problem

    cf = CostField.from_costmap(block, 0.3)
    with problem(cf, (2.0, 10.0, None), (18.0, 10.0, None)) as prob:
        bit = prob.make_planner("bitstar")
        assert bit.getPruning() is False
        del bit
    for space in ("dubins", "reeds_shepp"):
        cfg = PlannerConfig(planner="bitstar", state_space=space, time_limit_s=0.3, extra_time_s=30.0)
        res = plan(block, (2.0, 10.0, 0.0), (18.0, 10.0, 0.0), 0.3, cfg)
        assert res.solved and res.planner == "bitstar", res.status


def test_the_library_the_command_line_and_the_demo_share_one_default_threshold():
    import inspect

    from stability_nav.app.cli import plan as plan_cli
    from stability_nav.app.demo import DemoConfig
    from stability_nav.planners import DEFAULT_THRESHOLD
    from stability_nav.planners import plan as plan_module

    assert DEFAULT_THRESHOLD == 0.3
    assert inspect.signature(plan_module.plan).parameters["threshold"].default == DEFAULT_THRESHOLD
    assert inspect.signature(plan_cli.plan).parameters["threshold"].default == DEFAULT_THRESHOLD
    assert DemoConfig().threshold == DEFAULT_THRESHOLD
