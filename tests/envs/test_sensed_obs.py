"""RoughTerrainNav-v0 with terrain_obs="sensed": no class ids, the range sensor's heights, unknown ground, seeds."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from stability_nav.envs.nav_env import HEAD_SIZE, RoughTerrainNavEnv, observation_parts, observation_size
from stability_nav.envs.sensed_obs import ENV_SENSOR, UNKNOWN_PREDICTION, SensedObsConfig
from stability_nav.errors import CheckpointNotFoundError, ConfigError
from stability_nav.maps import TerrainMap
from stability_nav.terrain import TERRAIN_CLASSES

P = 8
P2 = P * P
#: A small, quick env: 10 m map, 5 s episodes, no estimator.
SMALL = {"map_size_m": 10.0, "estimator": None, "max_episode_seconds": 5.0}
SENSED = {**SMALL, "terrain_obs": "sensed"}


def _parts(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(heights, second block) of the terrain part, each (P, P)."""
    return obs[HEAD_SIZE : HEAD_SIZE + P2].reshape(P, P), obs[HEAD_SIZE + P2 : HEAD_SIZE + 2 * P2].reshape(P, P)


def _drive(env: RoughTerrainNavEnv, seed: int, actions: np.ndarray) -> list[np.ndarray]:
    obs = [env.reset(seed=seed)[0]]
    for a in actions:
        obs.append(env.step(a)[0])
    return obs


@pytest.fixture(scope="module")
def sensed():
    e = RoughTerrainNavEnv(**SENSED)
    yield e
    e.close()


def _twin_maps() -> tuple[TerrainMap, TerrainMap]:
    """Two maps of the same surface whose class ids differ ahead of the start: class 1 is a twin of class 0 (the
    same terrain under another name), so every class synthesises the same heights and the blend is exact."""
    rocks = TERRAIN_CLASSES["dirt_rocks"]
    twin = dataclasses.replace(rocks, name="dirt_rocks_twin")
    a = np.zeros((100, 100), np.int16)
    b = a.copy()
    b[30:70, 35:70] = 1  # x 3.5-7 m, y 3-7 m: the patch ahead sees it, the tyres do not reach it in 1 s
    pose = {"start": (1.5, 5.0, 0.0), "goal": (9.0, 5.0, 0.0)}
    return TerrainMap(a, (rocks, twin), 0.1, **pose), TerrainMap(b, (rocks, twin), 0.1, **pose)


def test_maps_with_the_same_heights_and_other_class_ids_give_the_same_sensed_observation():
    ma, mb = _twin_maps()
    slow = np.tile(np.array([[0.3, 0.0]], np.float32), (10, 1))  # 1 s, about 0.3 m
    runs = {}
    for mode in ("oracle", "sensed"):
        for name, tmap in (("a", ma), ("b", mb)):
            env = RoughTerrainNavEnv(terrain_map=tmap, **{**SMALL, "terrain_obs": mode})
            runs[mode, name] = _drive(env, 3, slow)
            assert env.sim.data.qpos[0] < 2.3  # the front tyres (0.35 m ahead) stay on class 0
            if mode == "oracle":
                runs["hf", name] = env._tw.heightfield.heights_m.copy()
            env.close()
    np.testing.assert_array_equal(runs["hf", "a"], runs["hf", "b"])  # the same surface ...
    oracle_a, oracle_b = np.array(runs["oracle", "a"]), np.array(runs["oracle", "b"])
    assert not np.array_equal(oracle_a, oracle_b)  # ... whose class ids the oracle observation shows
    np.testing.assert_array_equal(oracle_a[:, : HEAD_SIZE + P2], oracle_b[:, : HEAD_SIZE + P2])
    assert (oracle_b[-1, HEAD_SIZE + P2 :] == 1).any() and (oracle_a[-1, HEAD_SIZE + P2 :] == 0).all()
    sensed_a, sensed_b = np.array(runs["sensed", "a"]), np.array(runs["sensed", "b"])
    assert sensed_a.tobytes() == sensed_b.tobytes()  # the sensed observation holds no class id
    assert sensed_a[-1, HEAD_SIZE + P2 :].sum() > 10  # and it did sense the ground ahead


def test_layout_shapes_and_bounds(sensed):
    obs, _ = sensed.reset(seed=0)
    space = sensed.observation_space
    assert obs.shape == space.shape == (observation_size(P, terrain_obs="sensed"),) == (HEAD_SIZE + 2 * P2,)
    assert list(sensed.observation_structure)[-2:] == ["sensed_heights_m", "sensed_known"]
    assert sum(sensed.observation_structure.values()) == obs.size
    np.testing.assert_array_equal(space.low[HEAD_SIZE + P2 :], 0.0)
    np.testing.assert_array_equal(space.high[HEAD_SIZE + P2 :], 1.0)
    assert space.high[HEAD_SIZE] == 10.0 and space.low[HEAD_SIZE] == -10.0
    rng = np.random.default_rng(0)
    for _ in range(15):
        obs, *_ = sensed.step(rng.uniform(-1, 1, 2).astype(np.float32))
        assert space.contains(obs)
        assert set(np.unique(obs[HEAD_SIZE + P2 :])) <= {0.0, 1.0}
    with_window = observation_parts(P, include_imu_window=True, terrain_obs="sensed", near2far=True)
    assert [name for name, *_ in with_window][-4:] == [
        "sensed_heights_m",
        "sensed_known",
        "near2far_instability",
        "imu_window",
    ]
    assert sum(n for *_, n in with_window) == HEAD_SIZE + 3 * P2 + 1600


def test_sensed_heights_are_the_surface_where_known_and_zero_where_unknown():
    """Against the oracle's true heights of the same episode (the sensor changes neither physics nor draws)."""
    drive = np.tile(np.array([[0.6, 0.1]], np.float32), (25, 1))
    got = {}
    for mode in ("oracle", "sensed"):
        env = RoughTerrainNavEnv(**{**SMALL, "terrain_obs": mode})
        got[mode] = np.array(_drive(env, 1, drive))
        env.close()
    np.testing.assert_array_equal(got["oracle"][:, :HEAD_SIZE], got["sensed"][:, :HEAD_SIZE])  # same episode
    truth = got["oracle"][:, HEAD_SIZE : HEAD_SIZE + P2]
    heights = got["sensed"][:, HEAD_SIZE : HEAD_SIZE + P2]
    known = got["sensed"][:, HEAD_SIZE + P2 :] == 1.0
    assert np.all(heights[~known] == 0.0)  # unknown: the fill value, told apart by the mask
    assert not known[0].reshape(P, P)[0].any()  # at the start, the ground right in front lies below the rays
    assert known[0].mean() > 0.2 and known[-1].mean() > known[0].mean()  # the map fills as the robot drives
    err = (heights - truth)[known]
    # range noise (1 cm), the 0.1 m cell about the point and the odometry ground reference (ride height)
    assert abs(np.median(err)) < 0.01 and np.percentile(np.abs(err), 95) < 0.04


def test_points_outside_the_map_are_unknown():
    tmap = TerrainMap(np.zeros((100, 100), np.int16), ("grass",), 0.1, start=(8.5, 5.0, 0.0), goal=(9.5, 5.0, 0.0))
    env = RoughTerrainNavEnv(terrain_map=tmap, **{**SENSED, "reset_noise_scale": 0.0})
    obs, _ = env.reset(seed=0)
    env.close()
    known = _parts(obs)[1]
    assert not known[4:].any()  # rows 2.25 m ahead and on lie beyond the map's edge 1.5 m ahead
    assert known[:4].any()


def test_same_seed_same_sensed_episode_and_gymnasium_check_env(sensed):
    from gymnasium.utils.env_checker import check_env

    other = RoughTerrainNavEnv(**SENSED)
    actions = np.random.default_rng(5).uniform(-1, 1, (12, 2)).astype(np.float32)
    a, b = _drive(sensed, 7, actions), _drive(other, 7, actions)
    other.close()
    assert np.array(a).tobytes() == np.array(b).tobytes()
    c = _drive(sensed, 8, actions[:3])
    assert not np.array_equal(_parts(a[3])[0], _parts(c[3])[0])  # another seed: other yaw and range noise
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(sensed, skip_render_check=True)


def test_sensed_config_from_a_dict_and_bad_settings():
    cfg = SensedObsConfig.of({"sensor": {"n_horizontal": 8, "n_vertical": 4, "rate_hz": 5.0}, "sample_cells": 3})
    assert cfg.sensor == dataclasses.replace(ENV_SENSOR, n_horizontal=8, n_vertical=4, rate_hz=5.0)
    assert cfg.sample_cells == 3 and SensedObsConfig.of(None) == SensedObsConfig()
    assert SensedObsConfig.of(dataclasses.asdict(SensedObsConfig())) == SensedObsConfig()  # a run's config.json
    for kwargs, match in (
        ({**SENSED, "terrain_obs": "lidar"}, "terrain_obs must be one of"),
        ({**SENSED, "sensed_obs": {"rays": 3}}, r"unknown fields \['rays'\]"),
        ({**SENSED, "sensed_obs": {"sample_cells": 2}}, "must be odd"),
        ({**SENSED, "sensed_obs": {"sensor": {"n_vertical": 0}}}, "n_vertical"),
        ({**SMALL, "near2far": "model.pt"}, "near2far needs terrain_obs='sensed'"),
    ):
        with pytest.raises(ConfigError, match=match):
            RoughTerrainNavEnv(**kwargs)
    with pytest.raises(CheckpointNotFoundError):
        RoughTerrainNavEnv(**SENSED, near2far="missing_near2far.pt")


def _near2far_model(resolution_m: float = 0.1):
    """A near-to-far model of the default architecture with seeded, untrained weights."""
    import torch

    from stability_nav.estimator.near2far.model import InputSpec, Near2FarModel, Near2FarNet

    torch.manual_seed(0)
    return Near2FarModel(Near2FarNet(patch_cells=17).eval(), InputSpec(resolution_m=resolution_m))


def test_the_near_to_far_prediction_ahead_is_the_models_on_the_sensed_map(tmp_path):
    from stability_nav.estimator.near2far.model import save_near2far

    model = _near2far_model()
    path = save_near2far(tmp_path / "n2f.pt", model)
    env = RoughTerrainNavEnv(**SENSED, near2far=path)
    assert env.observation_space.shape == (HEAD_SIZE + 3 * P2,)
    assert env.observation_space.low[-1] == UNKNOWN_PREDICTION
    for _ in range(2):
        obs, _ = env.reset(seed=2)
        for _ in range(15):
            obs, *_ = env.step(np.array([1.0, 0.0], np.float32))
    pred = obs[HEAD_SIZE + 2 * P2 :]
    pos, _, lin, _ = env.sim.body_state()
    x, y = env._patch_points(pos, env.sim.yaw_rad)[:, :P2]  # the patch points (the last one is base_link)
    patches = env._sensed.mapper.patches(x, y, 17)
    v = float(np.clip(abs(lin[0]), 0.5, 1.5))
    want = model.predict(patches, np.full(P2, v, np.float32))
    env.close()
    np.testing.assert_allclose(pred, np.where(np.isfinite(want), want, UNKNOWN_PREDICTION), atol=1e-6)
    assert (pred == UNKNOWN_PREDICTION).any() and ((pred >= 0) & (pred <= 1)).any()  # both cases occur
    with pytest.raises(ConfigError, match=r"0.2 m cells .* pass sensed_obs"):
        RoughTerrainNavEnv(**SENSED, near2far=_near2far_model(0.2))
