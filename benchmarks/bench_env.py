"""Benchmark of RoughTerrainNav-v0: env steps per second against raw ``mj_step`` of the same physics.

Measured in one run, interleaved in rounds (median over rounds) because other processes share the CPU:

1. raw ``mj_step`` of the env's own model (and of a field-trial world) -> equivalent env steps/s
   (``physics_hz / control_hz`` = 60 physics steps per env step);
2. 1 env: cost off (``estimator=None``), cost per env (the env's own estimator);
3. 8 envs in one process (``SyncVectorEnv``): cost off, cost per env (8 estimator calls per step), batched
   cost (:class:`~stability_nav.envs.wrappers.StabilityCostVector`, one forward pass of 8 per step);
4. the sensed terrain observation (``terrain_obs="sensed"``: the range sensor's rays every control step, or every
   second one at 5 Hz, the default; with ``--near2far CKPT`` also the near-to-far prediction), 1 env with the cost
   off and 8 envs with the batched cost, each also as a ratio to the same configuration without it.

Overhead ratio = (time of the env steps) / (time of the same number of raw physics steps), from the process's
CPU time (``time.process_time``), which other processes on the shared cores disturb far less than wall time;
steps/s are given from both.

Usage: ``python benchmarks/bench_env.py [--steps 100] [--rounds 3] [--size 30] [--near2far CKPT]
[--out benchmarks/results/env.md]``
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import dataclasses

import gymnasium as gym
import mujoco
import numpy as np

from stability_nav.envs import NAV_ENV_ID, RobotSim, WorldSpec
from stability_nav.envs.nav_env import RoughTerrainNavEnv
from stability_nav.envs.sensed_obs import ENV_SENSOR, SensedObsConfig
from stability_nav.envs.wrappers import StabilityCostVector
from stability_nav.estimator import load_default
from stability_nav.terrain import TERRAIN_CLASSES


class Clock:
    """Wall and CPU time of a block: ``with Clock() as c: ...`` then ``c.wall``, ``c.cpu`` (s)."""

    def __enter__(self) -> Clock:
        self._w, self._c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc) -> None:
        self.wall, self.cpu = time.perf_counter() - self._w, time.process_time() - self._c


def raw_steps_per_s(model: mujoco.MjModel, data: mujoco.MjData, n: int) -> tuple[float, float]:
    """Raw ``mj_step`` rate (wall, CPU steps/s) on a copy of the state under the current controls."""
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:], d.ctrl[:] = data.qpos, data.qvel, data.ctrl
    mujoco.mj_forward(model, d)
    with Clock() as c:
        for _ in range(n):
            mujoco.mj_step(model, d)
    return n / c.wall, n / c.cpu


def _action(i: int, k: int | None = None) -> np.ndarray:
    a = np.array([0.8, 0.3 * np.sin(0.05 * i)], np.float32)
    return a if k is None else np.tile(a, (k, 1))


def single_env_rate(env: gym.Env, steps: int, seed: int) -> tuple[float, float]:
    env.reset(seed=seed)
    for i in range(12):  # past the first full window, so the cost runs
        env.step(_action(i))
    with Clock() as c:
        for i in range(steps):
            _, _, term, trunc, _ = env.step(_action(i))
            if term or trunc:
                env.reset()
    return steps / c.wall, steps / c.cpu


def vector_env_rate(venv, steps: int, seed: int) -> tuple[float, float]:
    """Env steps/s summed over the sub-envs (vector steps/s times num_envs), wall and CPU."""
    venv.reset(seed=seed)
    for i in range(12):
        venv.step(_action(i, venv.num_envs))
    with Clock() as c:
        for i in range(steps):
            venv.step(_action(i, venv.num_envs))
    return steps * venv.num_envs / c.wall, steps * venv.num_envs / c.cpu


def _trial_world_rate(n: int) -> tuple[float, float]:
    sim = RobotSim(WorldSpec(terrain=TERRAIN_CLASSES["dirt_rocks"]), seed=0)
    sim.settle(0.5)
    sim.command(1.0, 0.0)
    sim.step(60)
    return raw_steps_per_s(sim.model, sim.data, n)


RAW = "raw mj_step, nav world (equiv. env steps/s)"
SENSED = f"sensed terrain ({ENV_SENSOR.n_rays} rays"


def sensed_kwargs(rate_hz: float, near2far: str | None = None) -> dict:
    """Env keyword arguments of the sensed observation with the default sensor scanning at ``rate_hz``."""
    cfg = SensedObsConfig(sensor=dataclasses.replace(ENV_SENSOR, rate_hz=rate_hz))
    return {"terrain_obs": "sensed", "sensed_obs": cfg, "near2far": near2far}


def sensed_envs(kw: dict, est, n_envs: int, near2far: str | None) -> dict[str, tuple[object, str]]:
    """The sensed-observation configurations: label -> (env or vector env, label of the same without the sensor)."""
    one, vec = "1 env, cost off", f"{n_envs} envs sync, batched cost"
    rate = ENV_SENSOR.rate_hz  # the default
    envs: dict[str, tuple[object, str]] = {}
    for hz in (10.0, rate):
        label = f"{one}, {SENSED} at {hz:g} Hz{', the default' if hz == rate else ''})"
        envs[label] = (RoughTerrainNavEnv(**kw, estimator=None, **sensed_kwargs(hz)), one)
    if near2far is not None:
        label = f"{one}, {SENSED} at {rate:g} Hz) + near-to-far"
        envs[label] = (RoughTerrainNavEnv(**kw, estimator=None, **sensed_kwargs(rate, near2far)), one)
    sub = gym.make_vec(
        NAV_ENV_ID, n_envs, vectorization_mode="sync", **kw, estimator=None, window_in_info=True, **sensed_kwargs(rate)
    )
    envs[f"{vec}, {SENSED} at {rate:g} Hz)"] = (StabilityCostVector(sub, estimator=est), vec)
    return envs


def run(steps: int, rounds: int, size_m: float, n_envs: int = 8, near2far: str | None = None) -> dict:
    kw = {"map_size_m": size_m, "max_episode_seconds": 1e6}
    est = load_default(num_threads=1)
    t0 = time.perf_counter()
    off = RoughTerrainNavEnv(**kw, estimator=None)
    build_s = time.perf_counter() - t0
    own = RoughTerrainNavEnv(**kw, estimator=est)
    per_action = off._steps_per_action
    vec_kw = {**kw, "estimator": None}
    v_off = gym.make_vec(NAV_ENV_ID, n_envs, vectorization_mode="sync", **vec_kw)
    v_own = gym.make_vec(NAV_ENV_ID, n_envs, vectorization_mode="sync", **{**kw, "estimator": est})
    v_bat = StabilityCostVector(
        gym.make_vec(NAV_ENV_ID, n_envs, vectorization_mode="sync", **vec_kw, window_in_info=True), estimator=est
    )
    sensed = sensed_envs(kw, est, n_envs, near2far)
    rows: dict[str, list[tuple[float, float]]] = {}
    relative: dict[str, list[float]] = {}  # sensed rows: CPU steps/s over the same round's row without the sensor
    for r in range(rounds):
        off.reset(seed=r)
        off.step(_action(0))
        raw_nav = raw_steps_per_s(off.sim.model, off.sim.data, steps * 30)
        raw_trial = _trial_world_rate(steps * 30)
        res = {
            RAW: (raw_nav[0] / per_action, raw_nav[1] / per_action),
            "raw mj_step, field-trial world (equiv.)": (raw_trial[0] / per_action, raw_trial[1] / per_action),
            "1 env, cost off": single_env_rate(off, steps, r),
            "1 env, cost per env": single_env_rate(own, steps, r),
            f"{n_envs} envs sync, cost off": vector_env_rate(v_off, steps // 4, r),
            f"{n_envs} envs sync, cost per env": vector_env_rate(v_own, steps // 4, r),
            f"{n_envs} envs sync, batched cost": vector_env_rate(v_bat, steps // 4, r),
        }
        for label, (e, base) in sensed.items():
            res[label] = (
                vector_env_rate(e, steps // 4, r) if base.startswith(f"{n_envs}") else single_env_rate(e, steps, r)
            )
            relative.setdefault(label, []).append(res[label][1] / res[base][1])
        for k, v in res.items():
            rows.setdefault(k, []).append(v)
        done = ", ".join(f"{k}: {v[0]:.1f}/{v[1]:.1f}" for k, v in res.items())
        print(f"round {r + 1}/{rounds} (wall/CPU steps/s): {done}", flush=True)
    for e in (off, own, v_off, v_own, v_bat, *(e for e, _ in sensed.values())):
        e.close()
    return {
        "wall": {k: statistics.median(w for w, _ in v) for k, v in rows.items()},
        "cpu": {k: statistics.median(c for _, c in v) for k, v in rows.items()},
        "relative": {k: statistics.median(v) for k, v in relative.items()},
        "build_s": build_s,
        "per_action": per_action,
    }


def write(res: dict, out: Path, steps: int, rounds: int, size_m: float, load: tuple) -> None:
    wall, cpu = res["wall"], res["cpu"]
    lines = [
        "# RoughTerrainNav-v0 speed (benchmarks/bench_env.py)",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores shared with other agents; "
        f"load average before / after: {load[0]:.2f} / {load[1]:.2f}. Map {size_m:g} m x {size_m:g} m, 5 cm "
        f"heightfield, control 10 Hz = {res['per_action']} physics steps per env step; median of {rounds} "
        f"interleaved rounds of {steps} env steps (vector: {steps // 4} vector steps). Building one env (map, "
        f"surface, model): {res['build_s']:.1f} s.",
        "",
        "| configuration | env steps/s (wall) | env steps/s (CPU time) | overhead vs raw mj_step (CPU time) |",
        "|---|---|---|---|",
    ]
    for k in wall:
        lines.append(f"| {k} | {wall[k]:.1f} | {cpu[k]:.1f} | {cpu[RAW] / cpu[k]:.2f}x |")
    lines += [
        "",
        "Overhead = (raw physics steps/s / 60) / env steps/s, both in CPU time of this process: 1.00x would be "
        "the env costing nothing beyond `mj_step`. The env's own work per step is the sensors of RobotSim "
        "(200 Hz IMU, GNSS, odometry), the per-tyre terrain-class contact update (100 Hz), the observation "
        "(patch lookup), the stability metrics and the cost. 'batched cost' runs the estimator once per vector "
        "step on all 8 windows. 'sensed terrain' rows add the range sensor (`terrain_obs=\"sensed\"`: "
        f"{ENV_SENSOR.n_horizontal} x {ENV_SENSOR.n_vertical} rays of `mj_multiRay` per scan, every control step "
        f"at 10 Hz or, the default, at {ENV_SENSOR.rate_hz:g} Hz), the elevation map and its lookup.",
        "",
        "The sensed observation's cost: its steps/s over those of the same configuration without it, in the same "
        "round (CPU time; median over rounds, which the shared machine disturbs less than the rates themselves):",
        "",
        "| configuration | steps/s relative to it without the sensor |",
        "|---|---|",
        *(f"| {k} | {v:.2f} |" for k, v in res["relative"].items()),
        "",
    ]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines))
    print("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--size", type=float, default=30.0)
    ap.add_argument("--near2far", default=None, help="A near-to-far checkpoint: also time its prediction.")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/env.md"))
    a = ap.parse_args()
    load0 = os.getloadavg()[0]
    res = run(a.steps, a.rounds, a.size, near2far=a.near2far)
    write(res, a.out, a.steps, a.rounds, a.size, (load0, os.getloadavg()[0]))


if __name__ == "__main__":
    main()
