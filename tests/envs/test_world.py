from __future__ import annotations

import mujoco
import numpy as np

from stability_nav.envs.heightfield import generate_heightfield
from stability_nav.envs.world import WorldSpec, build_model
from stability_nav.robot import SCOUT2
from stability_nav.terrain import TERRAIN_CLASSES


def _model():
    world = WorldSpec(terrain=TERRAIN_CLASSES["pavement"])
    xr, yr = world.field_ranges()
    return build_model(world, generate_heightfield(world.terrain, np.random.default_rng(0), x_range_m=xr, y_range_m=yr))


def test_geometry_and_mass_match_scout2():
    m = _model()
    pos = {n: m.body(f"carrier_{n}").pos for n in ("fl", "fr", "rl", "rr")}
    assert np.isclose(pos["fl"][0] - pos["rl"][0], SCOUT2.wheelbase_m)
    assert np.isclose(pos["fl"][1] - pos["fr"][1], SCOUT2.track_m)
    assert np.isclose(pos["fl"][2], -SCOUT2.axle_below_base_m)
    tyre = m.geom("tyre_fl")
    assert np.isclose(tyre.size[0], SCOUT2.wheel_radius_m) and np.isclose(2 * tyre.size[1], SCOUT2.wheel_width_m)
    assert np.isclose(m.body_subtreemass[m.body("base_link").id], SCOUT2.total_mass_kg)
    assert m.nu == 4 and all(m.actuator_forcerange[i][1] == SCOUT2.wheel_torque_limit_nm for i in range(4))


def test_suspension_preload_holds_rest_position_and_springs():
    m = _model()
    d = mujoco.MjData(m)
    mujoco.mj_step(m, d, nstep=1200)
    susp = [d.joint(f"susp_{n}").qpos[0] for n in ("fl", "fr", "rl", "rr")]
    assert np.all(np.abs(susp) < 0.01)  # loaded rest position within 1 cm of the joint's zero
    assert np.all(m.jnt_stiffness[[m.joint(f"susp_{n}").id for n in ("fl", "fr", "rl", "rr")]] > 0)


def test_terrain_contact_uses_terrain_friction():
    m = _model()
    terrain = m.geom("terrain")
    assert terrain.priority[0] > m.geom("tyre_fl").priority[0]
    assert np.isclose(terrain.friction[0], TERRAIN_CLASSES["pavement"].friction)
