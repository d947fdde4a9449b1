"""The cost field and the OMPL objective: exact integrals, admissible heuristic, grid reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stability_nav.planners.costmap import StabilityCostmap
from stability_nav.planners.field import CostField
from stability_nav.planners.reference import _edge_weights, grid_optimal_path


@pytest.fixture
def field():
    rng = np.random.default_rng(3)
    inst = np.sort(rng.uniform(0, 0.4, (3, 60, 80)).astype(np.float32), axis=0)
    return CostField.from_costmap(StabilityCostmap([0.5, 1.0, 1.5], inst, 0.1, (1.0, -2.0)), 0.3, weight=2.0)


def test_grid_walk_equals_the_exact_traversal(field):
    rng = np.random.default_rng(0)
    for _ in range(500):
        x0, x1 = rng.uniform(1.0, 9.0, 2)
        y0, y1 = rng.uniform(-2.0, 4.0, 2)
        if rng.random() < 0.2:
            x1 = x0
        rows, cols, lengths, inside = field.segment_cells(x0, y0, x1, y1)
        assert lengths.sum() == pytest.approx(math.hypot(x1 - x0, y1 - y0))
        keep = lengths > 1e-9 * math.hypot(x1 - x0, y1 - y0)
        exact = float(np.dot(lengths[keep], field.density[rows[keep], cols[keep]]))
        walk = field.segment_cost(x0, y0, x1, y1)
        assert walk == pytest.approx(exact, rel=1e-9) or (math.isinf(walk) and math.isinf(exact))


def test_cost_is_integrated_along_the_motion_not_at_its_ends():
    inst = np.zeros((1, 10, 30), np.float32)
    inst[0, :, 10:20] = 0.5  # a rough strip between two calm end points
    cf = CostField.from_costmap(StabilityCostmap([1.0], inst, 1.0), 0.6, weight=1.0)
    assert cf.segment_cost(0.5, 5.0, 29.5, 5.0) == pytest.approx(29.0 + 10 * 0.5)
    assert cf.density_at(0.5, 5.0) == 1.0 and cf.density_at(29.5, 5.0) == 1.0


def test_outside_and_untraversable_are_infinite():
    inst = np.zeros((1, 10, 10), np.float32)
    inst[0, 5, 5] = 0.9
    cf = CostField.from_costmap(StabilityCostmap([1.0], inst, 1.0), 0.3)
    assert math.isinf(cf.segment_cost(0.5, 5.5, 9.5, 5.5)) and not cf.segment_valid(0.5, 5.5, 9.5, 5.5)
    assert math.isinf(cf.segment_cost(0.5, 0.5, 10.5, 0.5))
    assert cf.segment_valid(0.5, 4.5, 9.5, 4.5)


@pytest.mark.parametrize("space", ["r2", "reeds_shepp", "dubins"])
def test_heuristic_is_admissible(field, space):
    from stability_nav.planners.ompl_setup import problem

    rng = np.random.default_rng(1)
    with problem(field, (1.5, -1.5, 0.0), (8.5, 3.5, 0.0), space, 0.5) as prob:
        s1, s2 = prob.space.allocState(), prob.space.allocState()
        checked = 0
        for _ in range(150):
            for s in (s1, s2):
                x, y, yaw = rng.uniform(1.0, 9.0), rng.uniform(-2.0, 4.0), rng.uniform(-math.pi, math.pi)
                if space == "r2":
                    s[0], s[1] = x, y
                else:
                    s.setX(x)
                    s.setY(y)
                    s.setYaw(yaw)
            true = prob.objective.motionCost(s1, s2).value()
            h = prob.objective.motionCostHeuristic(s1, s2).value()
            if math.isfinite(true):
                assert h <= true + 1e-9
                checked += 1
        assert checked > 20
        assert prob.stats.calls["motionCost"] >= 150


def test_grid_edges_use_the_same_integral_and_the_optimum_is_consistent(field):
    rng = np.random.default_rng(2)
    h, w = field.shape
    for di, dj in [(0, 1), (1, 1), (1, -1), (1, 2), (2, -1)]:
        weights = _edge_weights(field.density, di, dj, field.resolution_m)
        for _ in range(40):
            i, j = rng.integers(0, h), rng.integers(0, w)
            x0, y0 = 1.0 + (j + 0.5) * 0.1, -2.0 + (i + 0.5) * 0.1
            c = field.segment_cost(x0, y0, x0 + 0.1 * dj, y0 + 0.1 * di)
            assert c == pytest.approx(weights[i, j], rel=1e-9) or (math.isinf(c) and math.isinf(weights[i, j]))
    g16 = grid_optimal_path(field, (1.2, -1.8), (8.7, 3.8), 16)
    g8 = grid_optimal_path(field, (1.2, -1.8), (8.7, 3.8), 8)
    assert g16.cost == pytest.approx(field.polyline_cost(g16.xy), rel=1e-6)
    assert g16.cost <= g8.cost + 1e-9
