"""A terrain map realised in MuJoCo: per-class contact, no steps at patch borders, seeded surfaces."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from stability_nav.envs.sim import RobotSim
from stability_nav.envs.terrain_world import ContactSelector, blended_surface, realise_map
from stability_nav.maps import TerrainMap
from stability_nav.terrain import TERRAIN_CLASSES


def _two_class_map(left: str = "pavement", right: str = "dirt") -> TerrainMap:
    classes = np.zeros((40, 40), np.int16)
    classes[:, 20:] = 1  # x >= 10 m is the second class
    return TerrainMap(classes, (left, right), 0.5, start=(3.0, 10.0, 0.0), goal=(17.0, 10.0, 0.0), seed=0)


@pytest.fixture(scope="module")
def tw():
    return realise_map(_two_class_map(), seed=0, texture=False)


def test_contact_friction_and_softness_follow_the_class_under_each_tyre(tw):
    for x, name in ((3.0, "pavement"), (15.0, "dirt")):
        sim = RobotSim(tw.world, heightfield=tw.heightfield, start_xy_m=(x, 10.0))
        contacts = ContactSelector(sim.model, tw.terrain_map)
        contacts.update(sim.data)
        sim.settle(0.3)
        d, spec = sim.data, TERRAIN_CLASSES[name]
        assert d.ncon > 0
        assert {round(float(d.contact[i].friction[0]), 6) for i in range(d.ncon)} == {spec.friction}
        assert {round(float(d.contact[i].solref[0]), 6) for i in range(d.ncon)} == {spec.solref_timeconst_s}


def test_a_robot_straddling_a_border_uses_both_classes(tw):
    sim = RobotSim(tw.world, heightfield=tw.heightfield, start_xy_m=(10.0, 10.0))  # front axle on dirt
    contacts = ContactSelector(sim.model, tw.terrain_map)
    contacts.update(sim.data)
    sim.settle(0.3)
    mujoco.mj_forward(sim.model, sim.data)
    frictions = {round(float(sim.data.contact[i].friction[0]), 6) for i in range(sim.data.ncon)}
    assert frictions == {TERRAIN_CLASSES["pavement"].friction, TERRAIN_CLASSES["dirt"].friction}
    assert list(contacts.current) == [1, 1, 0, 0]  # fl, fr on dirt; rl, rr on pavement


def test_no_artificial_step_at_patch_borders():
    tmap = _two_class_map(left="grass")  # not pavement: its potholes are real steps, near a border or not
    cell = 0.05
    col = int(round(10.0 / cell))  # the border column
    smooth = blended_surface(tmap, 0, cell, blend_m=0.3).heights_m
    hard = blended_surface(tmap, 0, cell, blend_m=1e-3).heights_m
    interior = np.abs(np.diff(smooth[:, col + 40 :], axis=1)).max()  # inside the dirt, 2 m from the border
    border = np.abs(np.diff(smooth[:, col - 20 : col + 20], axis=1)).max()
    step = np.abs(np.diff(hard[:, col - 2 : col + 2], axis=1)).max()
    assert border <= 1.2 * interior
    assert step > 1.5 * interior  # the test can fail: a hard switch does step


def test_same_seed_same_surface():
    tmap = _two_class_map()
    a, b = (blended_surface(tmap, 4, 0.05, 0.3).heights_m for _ in range(2))
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a, blended_surface(tmap, 5, 0.05, 0.3).heights_m)
    start = blended_surface(tmap, 4, 0.05, 0.3).height_at(np.array([3.0]), np.array([10.0]))
    assert start == pytest.approx(0.0, abs=1e-3)  # level start pad


def test_the_goal_board_stands_behind_the_goal_facing_the_start_in_the_env_and_the_drive_worlds():
    from stability_nav.envs.terrain_world import GOAL_BOARD
    from stability_nav.planners.closed_loop import realise_for_drive

    tmap = _two_class_map()
    assert realise_map(tmap, seed=0, texture=False).marker_position_m is None
    board = realise_map(tmap, seed=0, board=GOAL_BOARD, texture=False)
    assert board.world.marker.size_m == GOAL_BOARD.size_m == 2.0 and GOAL_BOARD.behind_goal_m == 3.0
    x, y, z = board.marker_position_m
    ground = float(board.heightfield.height_at(np.array([20.0]), np.array([10.0]))[0])
    assert (x, y) == pytest.approx((17.0 + 3.0, 10.0)) and z == pytest.approx(ground + 1.5)
    drive = realise_for_drive(tmap, camera=True)
    assert drive.world.marker == board.world.marker and drive.marker_position_m == pytest.approx((x, y, z))
    sim = RobotSim(board.world, heightfield=board.heightfield, start_xy_m=(3.0, 10.0))
    np.testing.assert_allclose(sim.model.body("marker_board").pos, (x, y, z), atol=1e-5)


def test_classes_under_tyres_are_the_floored_cells_clipped_into_the_map():
    from stability_nav.envs.world import TERRAIN_BASE_AFFINITY, terrain_geom_name, tyre_contype

    rng = np.random.default_rng(0)
    classes = rng.integers(0, 3, (6, 8)).astype(np.int16)  # rows along y, columns along x
    names = ("pavement", "dirt", "grass")
    tmap = TerrainMap(classes, names, 0.5, start=(0.0, 3.0), goal=(2.5, 4.5), origin_m=(-1.0, 2.0))
    sim = RobotSim(realise_map(tmap, seed=0, texture=False).world, start_xy_m=(0.0, 3.0))
    contacts = ContactSelector(sim.model, tmap)
    tyres = [sim.model.geom(f"tyre_{n}").id for n in ("fl", "fr", "rl", "rr")]
    terrain_geoms = [sim.model.geom(terrain_geom_name(i)).id for i in range(3)]
    edges = [[-1.0, 2.0], [3.0, 5.0], [2.999999, 4.999999], [-1.0000001, 1.9999999], [0.5, 3.5], [1e9, -1e9]]
    points = np.concatenate([rng.uniform([-3.0, 0.0], [5.0, 6.0], (202, 2)), edges])  # in and outside the map
    for xy in points.reshape(-1, 4, 2):
        sim.data.geom_xpos[tyres, :2] = xy
        col = np.clip(np.floor((xy[:, 0] + 1.0) / 0.5), 0, 7).astype(int)
        row = np.clip(np.floor((xy[:, 1] - 2.0) / 0.5), 0, 5).astype(int)
        np.testing.assert_array_equal(contacts.classes_under_tyres(sim.data), classes[row, col])
        contacts.update(sim.data)
        aff = np.full(3, TERRAIN_BASE_AFFINITY)
        for tyre, c in enumerate(classes[row, col]):
            aff[c] += tyre_contype(tyre)
        np.testing.assert_array_equal(sim.model.geom_conaffinity[terrain_geoms], aff)
        np.testing.assert_array_equal(contacts.current, classes[row, col])
