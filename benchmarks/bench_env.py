"""Benchmark of RoughTerrainNav-v0: env steps per second against raw ``mj_step`` of the same physics.

Measured in one run, interleaved in rounds (median over rounds) because other processes share the CPU:

1. raw ``mj_step`` of the env's own model (and of a field-trial world) -> equivalent env steps/s
   (``physics_hz / control_hz`` = 60 physics steps per env step);
2. 1 env: cost off (``estimator=None``), cost per env (the env's own estimator); for cost off also paired with raw
   ``mj_step`` from the same states (each env step's 60 physics steps repeated on a copy of the state it started
   from, under its controls), which the terrain under the robot does not disturb;
3. 8 envs in one process (``SyncVectorEnv``): cost off, cost per env (8 estimator calls per step), batched
   cost (:class:`~stability_nav.envs.wrappers.StabilityCostVector`, one forward pass of 8 per step);
4. 2 envs as training vectorises them (:func:`~stability_nav.rl.training.make_training_env`, no normalisation):
   SB3 ``DummyVecEnv`` (1 process) and ``SubprocVecEnv`` (2 worker processes), cost off and cost per env.

Overhead ratio = (time of the env steps) / (time of the same number of raw physics steps), from CPU time
(``time.process_time``; for ``SubprocVecEnv`` the workers' CPU time from ``/proc`` added), which other processes
on the shared cores disturb far less than wall time; steps/s are given from both.

Usage: ``python benchmarks/bench_env.py [--steps 100] [--rounds 3] [--size 30] [--out benchmarks/results/env.md]``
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

import gymnasium as gym
import mujoco
import numpy as np

from stability_nav.envs import NAV_ENV_ID, RobotSim, WorldSpec
from stability_nav.envs.nav_env import RoughTerrainNavEnv
from stability_nav.envs.wrappers import StabilityCostVector
from stability_nav.estimator import load_default
from stability_nav.terrain import TERRAIN_CLASSES


class Clock:
    """Wall and CPU time of a block: ``with Clock() as c: ...`` then ``c.wall``, ``c.cpu`` (s).

    ``pids``: other processes (e.g. vector env workers) whose CPU time counts too.
    """

    def __init__(self, pids: tuple[int, ...] = ()) -> None:
        self.pids = pids

    def _cpu(self) -> float:
        return time.process_time() + sum(_proc_cpu_s(p) for p in self.pids)

    def __enter__(self) -> Clock:
        self._w, self._c = time.perf_counter(), self._cpu()
        return self

    def __exit__(self, *exc) -> None:
        self.wall, self.cpu = time.perf_counter() - self._w, self._cpu() - self._c


def _proc_cpu_s(pid: int) -> float:
    """User + system CPU time (s) of process ``pid`` so far (Linux ``/proc/<pid>/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime (fields 14, 15)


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


def paired_rates(env: RoughTerrainNavEnv, steps: int, seed: int) -> tuple[tuple[float, float], tuple[float, float]]:
    """(env, raw) (wall, CPU) steps/s: each env step, then its physics steps again with plain ``mj_step`` on a copy
    of the state it started from (its last controls; raw rates in equivalent env steps/s)."""
    env.reset(seed=seed)
    for i in range(12):
        env.step(_action(i))
    m, d = env.sim.model, env.sim.data
    copy, spec = mujoco.MjData(m), mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(m, spec))
    env_w = env_c = raw_w = raw_c = 0.0
    for i in range(steps):
        mujoco.mj_getState(m, d, state, spec)
        warmstart = d.qacc_warmstart.copy()
        with Clock() as c:
            _, _, term, trunc, _ = env.step(_action(i))
        env_w, env_c = env_w + c.wall, env_c + c.cpu
        mujoco.mj_setState(m, copy, state, spec)
        copy.qacc_warmstart[:], copy.ctrl[:] = warmstart, d.ctrl
        with Clock() as c:
            for _ in range(env._steps_per_action):
                mujoco.mj_step(m, copy)
        raw_w, raw_c = raw_w + c.wall, raw_c + c.cpu
        if term or trunc:
            env.reset()
    return (steps / env_w, steps / env_c), (steps / raw_w, steps / raw_c)


def vector_env_rate(venv, steps: int, seed: int) -> tuple[float, float]:
    """Env steps/s summed over the sub-envs (vector steps/s times num_envs), wall and CPU."""
    venv.reset(seed=seed)
    for i in range(12):
        venv.step(_action(i, venv.num_envs))
    with Clock() as c:
        for i in range(steps):
            venv.step(_action(i, venv.num_envs))
    return steps * venv.num_envs / c.wall, steps * venv.num_envs / c.cpu


def sb3_rate(venv, steps: int, seed: int) -> tuple[float, float]:
    """:func:`vector_env_rate` of an SB3 ``VecEnv`` (auto-reset), its worker processes' CPU time included."""
    venv.seed(seed)
    venv.reset()
    for i in range(12):
        venv.step(_action(i, venv.num_envs))
    pids = tuple(p.pid for p in getattr(venv.unwrapped, "processes", ()))
    with Clock(pids) as c:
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
PAIRED_ENV, PAIRED_RAW = "1 env, cost off (paired run)", "raw mj_step, the paired run's states (equiv.)"


def _training_envs(size_m: float, n_envs: int = 2) -> dict:
    """SB3 vector envs of ``n_envs`` as training makes them (one map, no normalisation), cost off and per env."""
    from stability_nav.rl.training import TrainConfig, make_training_env

    out = {}
    for vec in ("dummy", "subproc"):
        procs = "1 process" if vec == "dummy" else f"{n_envs} processes"
        for cost, kw in (("cost off", {"estimator": None}), ("cost per env", {})):
            cfg = TrainConfig(
                n_envs=n_envs, vec_env=vec, normalize=False, map_seeds=(0,), map_size_m=size_m, env_kwargs=kw
            )
            out[f"{n_envs} envs SB3 {'Dummy' if vec == 'dummy' else 'Subproc'}VecEnv ({procs}), {cost}"] = (
                make_training_env(cfg)
            )
    return out


def _round(envs: dict, r: int, steps: int, per_action: int, n_envs: int) -> dict[str, tuple[float, float]]:
    off, own, v_off, v_own, v_bat = (envs[k] for k in ("off", "own", "v_off", "v_own", "v_bat"))
    off.reset(seed=r)
    off.step(_action(0))
    raw_nav = raw_steps_per_s(off.sim.model, off.sim.data, steps * 30)
    raw_trial = _trial_world_rate(steps * 30)
    paired_env, paired_raw = paired_rates(off, steps // 2, r)
    res = {
        RAW: (raw_nav[0] / per_action, raw_nav[1] / per_action),
        "raw mj_step, field-trial world (equiv.)": (raw_trial[0] / per_action, raw_trial[1] / per_action),
        "1 env, cost off": single_env_rate(off, steps, r),
        "1 env, cost per env": single_env_rate(own, steps, r),
        "1 env, sensed terrain observation, cost off": single_env_rate(envs["sensed"], steps, r),
        "1 env, sensed observation + near-to-far ahead, cost off": single_env_rate(envs["sensed_n2f"], steps, r),
        PAIRED_ENV: paired_env,
        PAIRED_RAW: paired_raw,
        f"{n_envs} envs sync, cost off": vector_env_rate(v_off, steps // 4, r),
        f"{n_envs} envs sync, cost per env": vector_env_rate(v_own, steps // 4, r),
        f"{n_envs} envs sync, batched cost": vector_env_rate(v_bat, steps // 4, r),
    }
    for name, venv in envs["sb3"].items():
        res[name] = sb3_rate(venv, steps // 4, r)
    return res


def _near2far_model():
    """An untrained near-to-far model of the default size on the sensed map's cells (seeded; its forward pass
    costs what a trained one's does)."""
    import torch

    from stability_nav.envs.sensed_obs import SensedObsConfig
    from stability_nav.estimator.near2far.model import InputSpec, Near2FarModel, Near2FarNet

    with torch.random.fork_rng():
        torch.manual_seed(0)
        return Near2FarModel(net=Near2FarNet(), spec=InputSpec(resolution_m=SensedObsConfig().map_resolution_m))


def run(steps: int, rounds: int, size_m: float, n_envs: int = 8) -> dict:
    kw = {"map_size_m": size_m, "max_episode_seconds": 1e6}
    est = load_default(num_threads=1)
    t0 = time.perf_counter()
    off = RoughTerrainNavEnv(**kw, estimator=None)
    build_s = time.perf_counter() - t0
    vec_kw = {**kw, "estimator": None}
    envs = {
        "off": off,
        "own": RoughTerrainNavEnv(**kw, estimator=est),
        "v_off": gym.make_vec(NAV_ENV_ID, n_envs, vectorization_mode="sync", **vec_kw),
        "v_own": gym.make_vec(NAV_ENV_ID, n_envs, vectorization_mode="sync", **{**kw, "estimator": est}),
        "v_bat": StabilityCostVector(
            gym.make_vec(NAV_ENV_ID, n_envs, vectorization_mode="sync", **vec_kw, window_in_info=True), estimator=est
        ),
        "sb3": _training_envs(size_m),
        "sensed": RoughTerrainNavEnv(**kw, estimator=None, terrain_obs="sensed"),
        "sensed_n2f": RoughTerrainNavEnv(**kw, estimator=None, terrain_obs="sensed", near2far=_near2far_model()),
    }
    rows: dict[str, list[tuple[float, float]]] = {}
    for r in range(rounds):
        res = _round(envs, r, steps, off._steps_per_action, n_envs)
        for k, v in res.items():
            rows.setdefault(k, []).append(v)
        done = ", ".join(f"{k}: {v[0]:.1f}/{v[1]:.1f}" for k, v in res.items())
        print(f"round {r + 1}/{rounds} (wall/CPU steps/s): {done}", flush=True)
    for e in (
        *(envs[k] for k in ("off", "own", "v_off", "v_own", "v_bat", "sensed", "sensed_n2f")),
        *envs["sb3"].values(),
    ):
        e.close()
    return {
        "wall": {k: statistics.median(w for w, _ in v) for k, v in rows.items()},
        "cpu": {k: statistics.median(c for _, c in v) for k, v in rows.items()},
        "paired": [c / rc for (_, c), (_, rc) in zip(rows[PAIRED_ENV], rows[PAIRED_RAW], strict=True)],
        "build_s": build_s,
        "per_action": off._steps_per_action,
    }


def write(res: dict, out: Path, steps: int, rounds: int, size_m: float, load: tuple) -> None:
    wall, cpu = res["wall"], res["cpu"]
    paired = sorted(1.0 / p for p in res["paired"])
    lines = [
        "# RoughTerrainNav-v0 speed (benchmarks/bench_env.py)",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores shared with other processes; "
        f"load average before / after: {load[0]:.2f} / {load[1]:.2f}. Map {size_m:g} m x {size_m:g} m, 5 cm "
        f"heightfield, control 10 Hz = {res['per_action']} physics steps per env step; median of {rounds} "
        f"interleaved rounds of {steps} env steps (vector: {steps // 4} vector steps; paired run: {steps // 2} "
        f"env steps). Building one env (map, surface, model): {res['build_s']:.1f} s.",
        "",
        "| configuration | env steps/s (wall) | env steps/s (CPU time) | overhead vs raw mj_step (CPU time) |",
        "|---|---|---|---|",
    ]
    for k in wall:
        lines.append(f"| {k} | {wall[k]:.1f} | {cpu[k]:.1f} | {cpu[RAW] / cpu[k]:.2f}x |")
    lines += [
        "",
        "Overhead = (raw physics steps/s / 60) / env steps/s, both in CPU time: 1.00x would be the env costing "
        "nothing beyond `mj_step`. The env's own work per step is the sensors of RobotSim (200 Hz IMU, held back "
        "and delivered to the window in one batch per step), the per-tyre terrain-class contact update (100 Hz), "
        "the observation (patch lookup), the stability metrics and the cost. The 'sensed' rows replace the map's true "
        "heights and class ids ahead by the range sensor's elevation map (`terrain_obs='sensed'`; ray casts, map "
        "update and patch every step) and, last, add an untrained default near-to-far model's prediction ahead "
        "(its cost does not depend on its weights). 'batched cost' runs the estimator "
        "once per vector step on all 8 windows. The SB3 rows are the vector envs of training "
        "(`rl.training.make_training_env`, `vec_env` dummy / subproc) with 2 envs; their CPU time includes the "
        "worker processes', so their wall rate shows what the second process adds on this machine.",
        "",
        f"Paired: '1 env, cost off' against raw `mj_step` from the very states it stepped through (the rows "
        f"'{PAIRED_ENV}' / '{PAIRED_RAW}'), per round: " + ", ".join(f"{p:.2f}x" for p in paired) + ".",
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
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/env.md"))
    a = ap.parse_args()
    load0 = os.getloadavg()[0]
    res = run(a.steps, a.rounds, a.size)
    write(res, a.out, a.steps, a.rounds, a.size, (load0, os.getloadavg()[0]))


if __name__ == "__main__":
    main()
