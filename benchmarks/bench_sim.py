"""Benchmark of the simulated field trials (issue: simulated field trials).

Measures, in one run on this machine:
1. Physics throughput of a trial (sensors, controller, no camera) against raw ``mj_step`` of the same model
   for the same number of steps (ratio), and the real-time factor.
2. Recording throughput (simulated s per wall s) with the camera on, writing the mcap bag, at 424x240 and
   640x480, with the peak resident memory of the recording process.
3. Per terrain x speed (N trials each, physics only): std of vertical acceleration and of angular rate per
   1 s window while driving (mean over windows).

Usage: ``python benchmarks/bench_sim.py [--runs 3] [--out benchmarks/results/sim.md]``
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from stability_nav.envs.record import record_trial
from stability_nav.envs.sim import MemorySink
from stability_nav.envs.trial import PAPER_SPEEDS_MPS, TrialConfig, run_trial
from stability_nav.envs.world import CameraSpec
from stability_nav.spec import WINDOW_SPEC
from stability_nav.terrain import TERRAIN_CLASSES


def physics_ratio(terrain: str = "dirt_rocks", speed: float = 1.0) -> dict:
    cfg = TrialConfig(terrain=TERRAIN_CLASSES[terrain], speed_mps=speed, render=False)
    t0 = time.perf_counter()
    summary = run_trial(cfg, MemorySink())
    wall_trial = time.perf_counter() - t0
    sim = cfg.sim()
    n = int(round((summary.duration_s + cfg.settle_s) / sim.dt))
    sim.data.ctrl[:] = 0.0
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(sim.model, sim.data)
    wall_raw = time.perf_counter() - t0
    return {
        "sim_s": summary.duration_s,
        "steps": n,
        "wall_trial_s": wall_trial,
        "wall_raw_s": wall_raw,
        "ratio": wall_raw / wall_trial,
        "rtf_trial": summary.duration_s / wall_trial,
        "rtf_raw": summary.duration_s / wall_raw,
    }


def _record(args: tuple[int, int]) -> dict:
    width, height = args
    cfg = TrialConfig(terrain=TERRAIN_CLASSES["dirt"], speed_mps=1.0, camera=CameraSpec(width=width, height=height))
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        path, summary = record_trial(cfg, tmp)
        wall = time.perf_counter() - t0
        size = sum(f.stat().st_size for f in path.iterdir())
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {
        "res": f"{width}x{height}",
        "sim_s": summary.duration_s,
        "wall_s": wall,
        "frames": summary.n_frames,
        "sim_per_wall": summary.duration_s / wall,
        "bag_mb": size / 1e6,
        "peak_rss_mb": rss_mb,
    }


def recording_throughput() -> list[dict]:
    ctx = mp.get_context("spawn")
    out = []
    for res in ((424, 240), (640, 480)):
        with ctx.Pool(1) as pool:  # a fresh process each, so peak memory is per trial
            out.append(pool.apply(_record, (res,)))
    return out


def vibration_table(runs: int) -> list[dict]:
    rows = []
    for name, spec in TERRAIN_CLASSES.items():
        for v in PAPER_SPEEDS_MPS:
            az, gy = [], []
            for run in range(runs):
                sink = MemorySink()
                s = run_trial(TrialConfig(terrain=spec, speed_mps=v, run=run, render=False), sink)
                a = sink.arrays()
                t = (a["imu_t"] - a["imu_t"][0]) / 1e9
                sel = (t > s.drive_start_s + 1.0) & (t < s.drive_end_s)
                n = sel.sum() // WINDOW_SPEC.length * WINDOW_SPEC.length
                acc = a["imu_accel"][sel][:n].reshape(-1, WINDOW_SPEC.length, 3)
                gyr = a["imu_gyro"][sel][:n].reshape(-1, WINDOW_SPEC.length, 3)
                az.append(acc[:, :, 2].std(axis=1))
                gy.append(np.linalg.norm(gyr.std(axis=1), axis=1))
            az_all, gy_all = np.concatenate(az), np.concatenate(gy)
            rows.append(
                {
                    "cell": f"{name}_{v:.1f}",
                    "windows": az_all.size,
                    "std_az": az_all.mean(),
                    "std_az_sd": az_all.std(),
                    "std_gyro": gy_all.mean(),
                    "std_gyro_sd": gy_all.std(),
                }
            )
    return rows


def report(phys: dict, rec: list[dict], vib: list[dict], runs: int) -> str:
    lines = [
        "# Simulated field trials: benchmark",
        "",
        f"Machine: {os.cpu_count()} CPU(s), MuJoCo {mujoco.__version__}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}.",
        "",
        "## 1. Physics throughput (dirt_rocks, 1.0 m/s, no camera)",
        "",
        "| sim s | steps | trial wall s | raw mj_step wall s | raw/trial ratio | RTF trial | RTF raw |",
        "|---|---|---|---|---|---|---|",
        f"| {phys['sim_s']:.1f} | {phys['steps']} | {phys['wall_trial_s']:.2f} | {phys['wall_raw_s']:.2f} | "
        f"{phys['ratio']:.2f} | {phys['rtf_trial']:.1f} | {phys['rtf_raw']:.1f} |",
        "",
        "## 2. Recording throughput (dirt, 1.0 m/s, camera on, mcap bag written)",
        "",
        "| resolution | sim s | wall s | frames | sim s / wall s | bag MB | peak RSS MB |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['res']} | {r['sim_s']:.1f} | {r['wall_s']:.1f} | {r['frames']} | {r['sim_per_wall']:.2f} | "
        f"{r['bag_mb']:.1f} | {r['peak_rss_mb']:.0f} |"
        for r in rec
    ]
    lines += [
        "",
        f"## 3. Vibration per 1 s window while driving ({runs} trials per cell, physics only)",
        "",
        "| terrain_speed | windows | std accel_z (m/s^2) mean ± sd | std gyro norm (rad/s) mean ± sd |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {r['cell']} | {r['windows']} | {r['std_az']:.3f} ± {r['std_az_sd']:.3f} | "
        f"{r['std_gyro']:.4f} ± {r['std_gyro_sd']:.4f} |"
        for r in vib
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "sim.md")
    args = ap.parse_args()
    text = report(physics_ratio(), recording_throughput(), vibration_table(args.runs), args.runs)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
