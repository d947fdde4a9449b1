"""RoughTerrainNav-v0: registration, Gymnasium and SB3 conformance, determinism, vector envs, bad input."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import stability_nav.envs  # noqa: F401  (registers the env)
from stability_nav.envs import NAV_ENV_ID, NAV_ENV_IMPORT_ID
from stability_nav.envs.nav_env import RoughTerrainNavEnv
from stability_nav.errors import ConfigError
from stability_nav.spec import WINDOW_SPEC, WindowSpec

#: A small, quick env: 10 m map, 5 s episodes, no estimator.
SMALL = {"map_size_m": 10.0, "estimator": None, "max_episode_seconds": 5.0}


class CountingEstimator:
    """A stand-in estimator: score = mean |accel_z - 9.81| clipped to [0, 1]; counts forward passes."""

    def __init__(self, spec: WindowSpec = WINDOW_SPEC) -> None:
        self.spec = spec
        self.calls: list[int] = []

    def predict(self, windows: np.ndarray) -> np.ndarray:
        w = np.asarray(windows, np.float32)
        assert w.ndim == 3 and w.shape[1:] == WINDOW_SPEC.shape
        self.calls.append(len(w))
        return np.clip(np.abs(w[:, 5] - 9.81).mean(axis=1), 0.0, 1.0).astype(np.float32)


@pytest.fixture(scope="module")
def env():
    e = RoughTerrainNavEnv(**{**SMALL, "estimator": CountingEstimator()})
    yield e
    e.close()


def _rollout(e: gym.Env, seed: int, n: int) -> list:
    rng = np.random.default_rng(123)
    out = [e.reset(seed=seed)]
    for _ in range(n):
        out.append(e.step(rng.uniform(-1, 1, 2).astype(np.float32)))
    return out


def test_registered_on_import():
    spec = gym.spec(NAV_ENV_ID)
    assert spec.entry_point == "stability_nav.envs.nav_env:RoughTerrainNavEnv"


def test_gymnasium_check_env_without_warnings(env):
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)


def test_sb3_check_env(env):
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, warn=True)


def test_same_seed_same_episode_bit_for_bit(env):
    other = RoughTerrainNavEnv(**{**SMALL, "estimator": CountingEstimator()})
    a, b = _rollout(env, 7, 25), _rollout(other, 7, 25)
    other.close()
    for x, y in zip(a, b, strict=True):
        for u, v in zip(x, y, strict=True):
            if isinstance(u, np.ndarray):
                assert u.tobytes() == v.tobytes()
            else:
                assert u == v
    c = _rollout(env, 8, 3)
    assert not np.array_equal(a[3][0], c[3][0])  # another seed, another episode (yaw and sensor noise)


def test_observation_layout_info_and_cost(env):
    obs, info = env.reset(seed=1)
    assert obs.shape == env.observation_space.shape == (22 + 2 * 64,)
    assert sum(env.observation_structure.values()) == obs.size
    assert info["cost"] == 0.0 and info["cost_valid"] is False
    assert obs[2] == pytest.approx(info["distance_to_goal"], rel=1e-5)
    for _ in range(12):  # 1.2 s: the first full window comes after 1 s
        obs, reward, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
    assert info["cost_valid"] and 0.0 <= info["cost"] <= 1.0
    terms = {k: v for k, v in info.items() if k.startswith("reward_")}
    assert set(terms) == {f"reward_{n}" for n in ("progress", "time", "goal", "cost", "out_of_arena", "rollover")}
    assert reward == pytest.approx(sum(terms.values()))
    assert terms["reward_cost"] == pytest.approx(-1.0 * info["cost"])
    assert terms["reward_progress"] > 0  # driving toward the goal
    assert info["n_support"] >= 3.0 and info["fasm_rad"] > 0 and -1.0 <= info["ltr"] <= 1.0
    assert info["terrain_name"] in env.terrain_map.class_names
    assert env.imu_window().shape == WINDOW_SPEC.shape
    assert env.imu_window()[6, -1] == pytest.approx(obs[3], abs=0.05)  # vx channel = body velocity


def test_time_limit_truncates_and_goal_terminates():
    e = RoughTerrainNavEnv(**{**SMALL, "max_episode_seconds": 0.5})
    e.reset(seed=0)
    flags = [e.step(np.zeros(2, np.float32))[2:4] for _ in range(5)]
    assert flags[-1] == (False, True) and not any(t for t, _ in flags)
    e2 = RoughTerrainNavEnv(**{**SMALL, "goal_radius_m": 100.0})
    e2.reset(seed=0)
    _, reward, term, trunc, info = e2.step(np.zeros(2, np.float32))
    assert term and not trunc and info["is_success"] and info["reward_goal"] == 10.0


def test_action_outside_space_is_clipped_and_bad_actions_raise(env):
    env.reset(seed=0)
    env.step(np.array([5.0, -5.0], np.float32))
    assert env.sim.target == pytest.approx((env.sim.robot.max_linear_speed_mps, -env.sim.robot.max_angular_speed_radps))
    with pytest.raises(ValueError, match="Action dimension mismatch"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0], np.float32))


def test_diverging_physics_truncates_with_physics_error(env, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo's default warning handler appends to ./MUJOCO_LOG.TXT
    env.reset(seed=0)
    env.sim.data.qvel[:] = np.nan
    obs, reward, term, trunc, info = env.step(np.zeros(2, np.float32))
    assert trunc and not term and reward == 0.0
    assert info["physics_error"] and np.all(np.isfinite(obs))
    env.reset(seed=0)  # and the env recovers on reset
    assert env.step(np.zeros(2, np.float32))[4]["physics_error"] == ""


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rough_classes": ("lava", "dirt")}, "lava"),
        ({"cost_weight": math.nan}, "cost_weight must be finite"),
        ({"cost_weight": math.inf}, "cost_weight must be finite"),
        ({"estimator": CountingEstimator(WindowSpec(rate_hz=100.0))}, "100.0 Hz"),
        ({"control_hz": 7.0}, "control_hz must divide"),
        ({"map_seed": -1}, "map_seed"),
        ({"render_mode": "depth"}, "render_mode"),
    ],
)
def test_bad_input_fails_at_construction(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        RoughTerrainNavEnv(**{**SMALL, **kwargs})


def test_make_vec_sync_and_async():
    for mode in ("sync", "async"):
        venv = gym.make_vec(NAV_ENV_ID, num_envs=2, vectorization_mode=mode, **{**SMALL, "max_episode_seconds": 0.3})
        obs, infos = venv.reset(seed=3)
        assert obs.shape == (2, 150)
        for _ in range(4):  # 3 steps end the episodes; the 4th is the next-step autoreset
            obs, rewards, term, trunc, infos = venv.step(np.zeros((2, 2), np.float32))
        assert obs.shape == (2, 150) and np.all(np.isfinite(obs))
        assert "cost" in infos and infos["cost"].shape == (2,)
        venv.close()


def test_sb3_subproc_vec_env():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = make_vec_env(
        NAV_ENV_IMPORT_ID,
        n_envs=2,
        seed=0,
        vec_env_cls=SubprocVecEnv,
        vec_env_kwargs={"start_method": "fork"},  # forkserver would re-import torch in each worker (~20 s)
        env_kwargs={**SMALL, "max_episode_seconds": 0.3},
    )
    venv.reset()
    dones = np.zeros(2, bool)
    for _ in range(3):
        _, _, dones, infos = venv.step(np.zeros((2, 2), np.float32))
    assert dones.all() and all("terminal_observation" in i for i in infos)
    venv.close()


def test_rgb_array_chase_view_shows_the_terrain():
    e = RoughTerrainNavEnv(**{**SMALL, "render_mode": "rgb_array", "width": 96, "height": 72})
    e.reset(seed=0)
    e.step(np.zeros(2, np.float32))
    img = e.render()
    e.close()
    assert img.shape == (72, 96, 3) and img.dtype == np.uint8
    assert img.reshape(-1, 3).std(axis=0).max() > 5  # not a blank frame
    assert e.metadata["render_fps"] == 10


def test_human_render_mode_needs_a_display(monkeypatch):
    from stability_nav.errors import RenderError

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(RenderError, match="display"):
        RoughTerrainNavEnv(**{**SMALL, "render_mode": "human"})


@pytest.mark.slow
def test_camera_episode_is_labelled_with_the_real_c3():
    from stability_nav.estimator.labels.episodes import episode_c3

    e = RoughTerrainNavEnv(**{**SMALL, "camera": True, "max_episode_seconds": 3.0})
    e.reset(seed=0)
    done = False
    while not done:
        *_, term, trunc, info = e.step(np.array([1.0, 0.0], np.float32))
        done = term or trunc
    rec = e.episode_recording()
    e.close()
    assert len(rec.sink.images) == 3 * 60  # 60 Hz label camera
    assert len(rec.window_end_ns) == 21  # windows scored from t = 1 s (200 samples) to 3 s, one per 0.1 s step
    c3 = episode_c3(rec, c3_max=1.0)
    assert np.isfinite(c3) and c3 >= 0.0  # the board behind the goal is detected


def test_chase_view_after_a_map_change_shows_the_new_map_whatever_context_was_current():
    """The next reset's map (height field and class texture) is uploaded to the env's own renderer even when
    another GL context was made current on this thread in between: the same frames as without that context."""
    from stability_nav.envs.sensors import thread_gl_context

    kw = {**SMALL, "render_mode": "rgb_array", "width": 96, "height": 72, "map_seed": [0, 1]}
    frames = []
    for other in (False, True):
        e = RoughTerrainNavEnv(**kw)
        e.reset(seed=0)
        first = e.render()
        if other:
            thread_gl_context(32, 24).make_current()  # another renderer's context is current now
        world = e._tw
        for seed in range(1, 50):  # the map of a reset is drawn from its seed: go on until the other one comes
            e.reset(seed=seed)
            if e._tw is not world:
                break
        frames.append((first, e.render()))
        e.close()
    (first, want), (first_other, got) = frames
    np.testing.assert_array_equal(first_other, first)
    assert np.abs(want.astype(int) - first).max() > 20  # the map changed in view
    np.testing.assert_array_equal(got, want)


def _obvious_obs(e: RoughTerrainNavEnv) -> np.ndarray:
    """The observation of the env's current state by the obvious path: every part of the docstring's table as
    its own array, concatenated, NaN -> 0, clipped into the bounds."""
    from scipy.ndimage import map_coordinates

    sim, tmap, hf = e.sim, e.terrain_map, e._tw.heightfield
    pos, _, lin, ang = sim.body_state()
    yaw = sim.yaw_rad
    bearing = math.atan2(tmap.goal[1] - pos[1], tmap.goal[0] - pos[0]) - yaw
    samples = e._sink.last(e._imu_per_action)[:, :6]
    p, c = e._patch, e._patch_m
    f, lft = np.meshgrid((np.arange(p) + 0.5) * c, ((p - 1) / 2 - np.arange(p)) * c, indexing="ij")
    x = (pos[0] + math.cos(yaw) * f - math.sin(yaw) * lft).ravel()
    y = (pos[1] + math.sin(yaw) * f + math.cos(yaw) * lft).ravel()
    coords = [(np.append(y, pos[1]) - hf.y0_m) / hf.cell_m, (np.append(x, pos[0]) - hf.x0_m) / hf.cell_m]
    h = map_coordinates(hf.heights_m, coords, order=1, mode="nearest")
    parts = [
        [math.cos(bearing), math.sin(bearing), math.hypot(tmap.goal[0] - pos[0], tmap.goal[1] - pos[1])],
        [lin[0], lin[1], ang[2]],
        list(sim.roll_pitch_rad),
        samples.mean(axis=0) if len(samples) else np.zeros(6),
        samples.std(axis=0) if len(samples) else np.zeros(6),
        e._last_action,
        h[:-1] - h[-1],
        tmap.class_at(x, y),
    ]
    if e._include_window:
        w = e.imu_window()
        parts.append(np.zeros(8 * WINDOW_SPEC.length) if w is None else w.ravel())
    obs = np.concatenate([np.asarray(q, np.float32).ravel() for q in parts])
    return np.clip(np.nan_to_num(obs), e.observation_space.low, e.observation_space.high)


def test_observation_equals_the_obvious_assembly_bit_for_bit():
    e = RoughTerrainNavEnv(**{**SMALL, "include_imu_window": True, "patch_cells": 5, "max_episode_seconds": 1.5})
    rng = np.random.default_rng(0)
    obs, info = e.reset(seed=4)
    for i in range(30):
        assert obs.tobytes() == _obvious_obs(e).tobytes(), i
        assert info["terrain_class"] == int(e.terrain_map.class_at(*e.sim.position_m[:2]))
        obs, _, term, trunc, info = e.step(rng.uniform(-1.5, 1.5, 2).astype(np.float32))
        if term or trunc:
            obs, info = e.reset()
    e.close()


def test_held_back_imu_samples_give_the_episode_of_one_message_per_sample(monkeypatch):
    """The window sink takes the IMU in batches; without that path (one message per sample, the velocity read
    off the MuJoCo data at each) every observation, reward and info is the same, bit for bit."""
    from stability_nav.envs.nav_env import WindowSink

    kw = {**SMALL, "estimator": CountingEstimator(), "window_in_info": True, "max_episode_seconds": 2.0}
    runs = []
    for batch in (True, False):
        if not batch:
            monkeypatch.setattr(WindowSink, "imu_batch", None)
        e = RoughTerrainNavEnv(**kw)
        rng, out = np.random.default_rng(1), [e.reset(seed=3)]
        for _ in range(45):  # past the first full window and a reset (2 s episodes)
            out.append(e.step(rng.uniform(-1, 1, 2).astype(np.float32)))
            if out[-1][2] or out[-1][3]:
                out.append(e.reset())
        runs.append(out)
        e.close()
    for x, y in zip(*runs, strict=True):
        for u, v in zip(x, y, strict=True):
            if isinstance(u, dict):
                assert u.keys() == v.keys()
                for k in u:
                    assert np.asarray(u[k]).tobytes() == np.asarray(v[k]).tobytes(), k
            else:
                assert np.asarray(u).tobytes() == np.asarray(v).tobytes()
