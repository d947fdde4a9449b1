"""Physics stability metrics from the tyre contacts: signs, limits and trends on a flat, tilted or pushed robot."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from stability_nav.envs.heightfield import Heightfield
from stability_nav.envs.physics_metrics import StabilityMeter, StabilityMetrics, stability_metrics
from stability_nav.envs.world import WorldSpec, build_model
from stability_nav.errors import ConfigError
from stability_nav.robot import RobotParams
from stability_nav.terrain import TERRAIN_CLASSES

ROBOT = RobotParams()


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    flat = Heightfield(np.zeros((41, 41), np.float32), -5.0, -5.0, 0.25)
    return build_model(WorldSpec(robot=ROBOT, terrain=TERRAIN_CLASSES["pavement"]), flat)


def _settle(model: mujoco.MjModel, tilt_deg: float = 0.0, push_n: float = 0.0, seconds: float = 2.0) -> mujoco.MjData:
    """Rest the robot for ``seconds`` with gravity tilted about x by ``tilt_deg`` (a side slope falling to
    the robot's right) and a lateral force ``push_n`` (N, towards -y) at the chassis."""
    a = math.radians(tilt_deg)
    model.opt.gravity[:] = (0.0, -9.81 * math.sin(a), -9.81 * math.cos(a))
    data = mujoco.MjData(model)
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base_link")
    data.xfrc_applied[body, 1] = -push_n
    for _ in range(int(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
    return data


@pytest.fixture(autouse=True)
def _level_gravity(model):
    yield
    model.opt.gravity[:] = (0.0, 0.0, -9.81)


def test_flat_ground_at_rest_is_stable_and_balanced(model) -> None:
    m = StabilityMeter(model, ROBOT)(_settle(model))
    assert m.n_support == 4
    # The support rectangle is wheelbase x track; the nearest edges are the axles, wheelbase / 2 away.
    assert m.ssm_m == pytest.approx(ROBOT.wheelbase_m / 2, abs=0.02)
    assert m.zmp_margin_m == pytest.approx(m.ssm_m, abs=1e-3)  # no acceleration: ZMP = CoM projection
    assert 0.5 < m.fasm_rad < math.pi / 2 and m.fasm_nm > 0
    assert abs(m.ltr) < 0.01
    info = StabilityMeter(model).info(_settle(model, seconds=0.5))
    assert set(info) == {"ssm_m", "fasm_rad", "fasm_nm", "zmp_margin_m", "ltr", "n_support"}
    assert all(isinstance(v, float) and math.isfinite(v) for v in info.values())


def test_tilting_lowers_the_margins_and_raises_load_transfer(model) -> None:
    meter = StabilityMeter(model, ROBOT)
    ms = [meter(_settle(model, tilt)) for tilt in (0.0, 15.0, 30.0, 40.0)]
    for key in ("ssm_m", "fasm_rad", "fasm_nm", "zmp_margin_m"):
        values = [getattr(m, key) for m in ms]
        assert all(b < a for a, b in zip(values, values[1:], strict=False)), (key, values)
        assert values[-1] > 0  # still standing
    ltr = [m.ltr for m in ms]
    assert all(b > a for a, b in zip(ltr, ltr[1:], strict=False)) and ltr[-1] > 0.6  # toward 1: right side loaded
    # Lateral force angle on a slope: the tip axis through the downhill wheels is atan(w / h) - tilt from gravity.
    assert ms[0].fasm_rad - ms[2].fasm_rad == pytest.approx(math.radians(30.0), abs=math.radians(8.0))


def test_a_lateral_push_shows_in_the_dynamic_margins_only(model) -> None:
    meter = StabilityMeter(model, ROBOT)
    rest, pushed = meter(_settle(model)), meter(_settle(model, push_n=150.0, seconds=1.0))
    assert pushed.ssm_m == pytest.approx(rest.ssm_m, abs=0.02)  # the static margin ignores forces
    assert pushed.ltr > 0.15 and pushed.fasm_rad < rest.fasm_rad and pushed.fasm_nm < rest.fasm_nm
    assert pushed.zmp_margin_m < rest.zmp_margin_m - 0.02


def test_no_support_gives_zero_margins_and_errors_name_the_model(model) -> None:
    data = mujoco.MjData(model)
    data.qpos[2] += 1.0  # lifted off the ground
    mujoco.mj_forward(model, data)
    assert stability_metrics(model, data) == StabilityMetrics(0.0, 0.0, 0.0, 0.0, 0.0, 0)
    bare = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom type='plane' size='1 1 1'/></worldbody></mujoco>")
    with pytest.raises(ConfigError, match="no body 'base_link'"):
        StabilityMeter(bare)
    no_tyres = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body name='base_link'><freejoint/><geom type='box' size='.1 .1 .1'/></body>"
        "</worldbody></mujoco>"
    )
    with pytest.raises(ConfigError, match="no tyre geom 'tyre_fl' for wheel 'fl'"):
        StabilityMeter(no_tyres)
