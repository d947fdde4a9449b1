"""Benchmark of the simulated field trials.

Measures, in one run on this machine:
1. Physics throughput of a trial (sensors, controller, no camera) against raw ``mj_step`` of the same model
   for the same number of steps (ratio), and the real-time factor.
2. Recording throughput with the camera on, writing the mcap bag (a short trial: dirt, 1.5 m/s, marker
   ``--marker-distance`` m ahead), at 424x240 and 640x480, and a curved 640x480 trial (the default training grid's
   slalom at 1.0 m/s, its board placed to stay in view), each in a fresh process (its first trial, which
   pays for the GL context, and the next run of the cell, as a grid worker records it): real-time factor (sim s
   per wall s, and per CPU s of the process, all threads), the raw ``mj_step`` real-time factor of the same
   model and steps measured in the same process (the baseline), and peak resident memory.
3. One 640x480 label-camera frame: the project's renderer (``envs.sensors.LabelRenderer``) against a plain
   ``mujoco.Renderer`` with shadows and reflections off (the renderer before), CPU ms per frame, same process.
4. Per terrain x speed (N trials each, physics only): std of vertical acceleration and of angular rate per
   1 s window while driving (mean over windows); ``--no-vibration`` keeps the previous run's table.

The machine's load average is recorded; on shared cores wall-clock factors fall with the load, CPU-time
factors much less.

Usage: ``python benchmarks/bench_sim.py [--runs 3] [--no-vibration] [--out benchmarks/results/sim.md]``
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import tempfile
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from stability_nav.envs.paths import CURVED_GRID
from stability_nav.envs.sim import MemorySink
from stability_nav.envs.trial import PAPER_SPEEDS_MPS, TrialConfig, run_trial
from stability_nav.envs.trial_bags import record_trial
from stability_nav.envs.world import CameraSpec
from stability_nav.marker import MarkerSpec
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


def _raw_steps(cfg: TrialConfig, n: int) -> float:
    """Wall seconds of ``n`` raw ``mj_step`` calls on ``cfg``'s model (no sensors, no rendering)."""
    sim = replace(cfg, render=False).sim()
    sim.data.ctrl[:] = 0.0
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(sim.model, sim.data)
    return time.perf_counter() - t0


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


#: The curved row's path (a slalom of the default training grid, its board placed to stay in view) and speed (m/s).
CURVED_PATH = CURVED_GRID[6]
CURVED_SPEED_MPS = 1.0


def _row_name(width: int, height: int, exposure_s: float, curved: bool = False) -> str:
    name = f"{width}x{height}" + (f", {exposure_s * 1e3:.1f} ms exposure" if exposure_s else "")
    return name + (f", {CURVED_PATH.tag} at {CURVED_SPEED_MPS:g} m/s with its board" if curved else "")


def _record(args: tuple[int, int, float, float, bool]) -> list[dict]:
    """The trial in this (fresh) process, then the next run of the same cell (what a grid worker sees next)."""
    return [_record_one(args, run, "first trial of the process" if run == 0 else "next trial") for run in (0, 1)]


def _record_one(args: tuple[int, int, float, float, bool], run: int, what: str) -> dict:
    width, height, distance, exposure_s, curved = args
    cfg = TrialConfig(
        terrain=TERRAIN_CLASSES["dirt"],
        speed_mps=CURVED_SPEED_MPS if curved else 1.5,
        run=run,
        marker=MarkerSpec(distance_m=distance),
        camera=CameraSpec(width=width, height=height, exposure_s=exposure_s),
        **({"path": CURVED_PATH} if curved else {}),
    )
    with tempfile.TemporaryDirectory() as tmp:
        t0, c0 = time.perf_counter(), _cpu_s()
        path, summary = record_trial(cfg, tmp)
        wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
        size = sum(f.stat().st_size for f in path.iterdir())
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    raw = _raw_steps(cfg, int(round((summary.duration_s + cfg.settle_s) * 600)))
    return {
        "res": f"{_row_name(width, height, exposure_s, curved)} ({what})",
        "sim_s": summary.duration_s,
        "wall_s": wall,
        "cpu_s": cpu,
        "frames": summary.n_frames,
        "rtf_wall": summary.duration_s / wall,
        "rtf_cpu": summary.duration_s / cpu,
        "rtf_raw": summary.duration_s / raw,
        "bag_mb": size / 1e6,
        "peak_rss_mb": rss_mb,
    }


def recording_throughput(distance: float, rounds: int = 3) -> list[dict]:
    """Each row's median over ``rounds`` rounds (the row groups' order rotated each round, so a burst of load
    on the shared cores does not land on one row), with the range of its wall RTF."""
    ctx = mp.get_context("spawn")
    # sharp frames at both sizes, 640x480 with the longest exposure of a 60 Hz camera (frames blurred), and that
    # camera on a curved trial (the default training grid's slalom, the board placed to stay in view)
    groups = [(424, 240, 0.0, False), (640, 480, 0.0, False), (640, 480, 1 / 60, False), (640, 480, 1 / 60, True)]
    runs: dict[str, list[dict]] = {}
    for k in range(rounds):
        for g in groups[k % len(groups) :] + groups[: k % len(groups)]:
            with ctx.Pool(1) as pool:  # a fresh process each, so peak memory is per trial
                for r in pool.apply(_record, ((*g[:2], distance, *g[2:]),)):
                    runs.setdefault(r["res"], []).append(r)
    order = [_row_name(*g) for g in groups]
    out = []
    for res in sorted(runs, key=lambda r: (order.index(r.split(" (")[0]), r)):
        rs = runs[res]
        row = {key: float(np.median([r[key] for r in rs])) for key in rs[0] if key != "res"}
        row["frames"] = int(row["frames"])
        row.update(
            res=res,
            rounds=len(rs),
            rtf_wall_min=min(r["rtf_wall"] for r in rs),
            rtf_wall_max=max(r["rtf_wall"] for r in rs),
            peak_rss_mb=max(r["peak_rss_mb"] for r in rs),
        )
        out.append(row)
    return out


def frame_cost(frames: int = 60) -> dict:
    """CPU ms per 640x480 label-camera frame: LabelRenderer against a plain mujoco.Renderer, interleaved."""
    cfg = TrialConfig(terrain=TERRAIN_CLASSES["dirt"], speed_mps=1.5)
    sim = cfg.sim()
    sim.settle(0.3)
    plain = mujoco.Renderer(sim.model, 480, 640)
    plain.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
    plain.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
    cpu = {"plain": 0.0, "label": 0.0}
    worst, worst_sky = 0, 0
    sim.command(1.5)
    for block in range(frames // 10):
        sim.step(60)
        for name in ("plain", "label") if block % 2 else ("label", "plain"):  # blocks of 10: no context ping-pong
            c0 = time.process_time()
            for _ in range(10):
                if name == "plain":
                    plain.update_scene(sim.data, camera="front_color", scene_option=sim._scene_opt)
                    a = plain.render()
                else:
                    b = sim.frame_rgb()
            cpu[name] += time.process_time() - c0
        diff = np.abs(a.astype(int) - b.astype(int)).max(axis=2)
        sky = np.flipud(sim._renderer._depth <= 0) if sim._renderer._depth is not None else np.zeros_like(diff, bool)
        worst = max(worst, int((diff[~sky] > 1).sum()))
        worst_sky = max(worst_sky, int(diff[sky].max()) if sky.any() else 0)
    plain.close()
    sim.close()
    n = frames // 10 * 10
    return {
        "plain_ms": 1e3 * cpu["plain"] / n,
        "label_ms": 1e3 * cpu["label"] / n,
        "px_off": worst,
        "sky_off": worst_sky,
        "n": n,
    }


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


def _load(avg) -> str:
    return ", ".join(f"{x:.1f}" for x in avg)


def report(phys: dict, rec: list[dict], frame: dict, vib: list[dict] | str, runs: int, loads) -> str:
    lines = [
        "# Simulated field trials: benchmark",
        "",
        f"Machine: {os.cpu_count()} CPU(s), MuJoCo {mujoco.__version__}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}; "
        f"load average (1, 5, 15 min) {_load(loads[0])} at the start, {_load(loads[1])} at the end "
        "(other agents share the cores).",
        "",
        "## 1. Physics throughput (dirt_rocks, 1.0 m/s, no camera)",
        "",
        "| sim s | steps | trial wall s | raw mj_step wall s | raw/trial ratio | RTF trial | RTF raw |",
        "|---|---|---|---|---|---|---|",
        f"| {phys['sim_s']:.1f} | {phys['steps']} | {phys['wall_trial_s']:.2f} | {phys['wall_raw_s']:.2f} | "
        f"{phys['ratio']:.2f} | {phys['rtf_trial']:.1f} | {phys['rtf_raw']:.1f} |",
        "",
        "## 2. Recording throughput (dirt, 1.5 m/s straight toward the marker, or the curved row's slalom at "
        "1.0 m/s; camera on, mcap bag written; a fresh process per row group, two trials in it; the exposure rows "
        "blur each frame by the camera's rotation, `CameraSpec.exposure_s`)",
        "",
        "RTF = simulated s per s. Baseline: raw `mj_step` RTF of the same model and steps in the same process.",
        "",
        f"Each row: the median of {rec[0]['rounds']} rounds (row groups in rotated order), the range of the wall "
        "RTF beside it; peak RSS is the largest.",
        "",
        "| resolution | sim s | frames | wall s | CPU s | RTF wall (range) | RTF CPU | raw mj_step RTF | "
        "RTF wall / raw | bag MB | peak RSS MB |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['res']} | {r['sim_s']:.1f} | {r['frames']} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | "
        f"{r['rtf_wall']:.2f} ({r['rtf_wall_min']:.2f}-{r['rtf_wall_max']:.2f}) | {r['rtf_cpu']:.2f} | "
        f"{r['rtf_raw']:.1f} | {r['rtf_wall'] / r['rtf_raw']:.3f} | {r['bag_mb']:.1f} | {r['peak_rss_mb']:.0f} |"
        for r in rec
    ]
    lines += [
        "",
        "## 3. One 640x480 label-camera frame (CPU ms, render + read back, interleaved blocks)",
        "",
        "| plain mujoco.Renderer | LabelRenderer | speed-up | scene pixels off by > 1 grey level (worst frame) "
        "| synthesised sky: largest difference (grey levels) |",
        "|---|---|---|---|---|",
        f"| {frame['plain_ms']:.1f} | {frame['label_ms']:.1f} | {frame['plain_ms'] / frame['label_ms']:.2f}x | "
        f"{frame['px_off']} (of {frame['n']} frames) | {frame['sky_off']} |",
        "",
    ]
    if isinstance(vib, str):
        lines.append(vib.rstrip("\n"))
    else:
        lines += [
            f"## 4. Vibration per 1 s window while driving ({runs} trials per cell, physics only)",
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


def previous_vibration(path: Path) -> str:
    """The vibration section of an earlier results file (for ``--no-vibration``), marked as such."""
    text = path.read_text() if path.exists() else ""
    at = max(text.find("## 3. Vibration"), text.find("## 4. Vibration"))
    if at < 0:
        return "## 4. Vibration: not measured (--no-vibration).\n"
    heading, body = text[at:].split("\n", 1)
    note = " - from the previous run, not re-measured"
    return f"## 4.{heading.split('.', 1)[1].replace(note, '')}{note}\n{body}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--marker-distance", type=float, default=7.0, help="Recording trials' marker distance (m).")
    ap.add_argument("--no-vibration", action="store_true", help="Skip table 4 (keep the previous run's).")
    ap.add_argument("--rounds", type=int, default=3, help="Rounds of the recording rows (each row: the median).")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "sim.md")
    args = ap.parse_args()
    load0 = os.getloadavg()
    phys, rec, frame = physics_ratio(), recording_throughput(args.marker_distance, args.rounds), frame_cost()
    vib = previous_vibration(args.out) if args.no_vibration else vibration_table(args.runs)
    text = report(phys, rec, frame, vib, args.runs, (load0, os.getloadavg()))
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
