"""Turning and the stability label: what the estimator predicts while steering, what the paper's and the
steering-compensated C3 count on curved trials, and how the compensated C3 follows the contact physics.
Writes ``results.md`` and ``results.json`` in ``--out`` (default: beside this file).

    MUJOCO_GL=egl python experiments/turning/run.py [--runs 2] [--jobs 2] [--estimator PATH] [--speeds 0.5 1.0 1.5]

1. Turning table: free drives holding one command (``DriveConfig.constant``: 12 s, seed 3, no turn-back),
   windows of 8 x 200 (stride 100) with the odometry velocity, mean predicted instability of the estimator
   (default: the shipped one) per terrain x speed x commanded yaw rate; again with each window's mean gyro z
   subtracted from its gyro z channel before predicting.
2. Ground truth by |yaw rate| band: curved trials (``stability_nav.envs.paths``: straight, arc 0.25, arc 0.5,
   slalom 0.5 rad/s peak), 424x240 camera, ``--runs`` runs, each labelled with the paper's C3 and the
   compensated C3 (``stability_nav.estimator.labels``); moving windows binned by |mean window gyro z|.
3. Physics check: on the same windows, the compensated C3 against the mean |LTR|, the 5th percentile of the
   SSM (``StabilityMeter`` sampled on the IMU stamps via ``run_trial(after_step=...)``) and the RMS of accel z
   less its window mean: Spearman and Pearson per terrain.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import shlex
import sys
import tempfile
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import pearsonr, spearmanr

from stability_nav.envs.drives import DriveConfig, run_drive
from stability_nav.envs.paths import PathSpec
from stability_nav.envs.physics_metrics import StabilityMeter
from stability_nav.envs.sim import RobotSim
from stability_nav.envs.trial import TrialConfig, is_curved_trial_id
from stability_nav.envs.trial_bags import record_trial
from stability_nav.envs.world import CameraSpec
from stability_nav.estimator.labels.c3 import label_recording, window_labels
from stability_nav.estimator.labels.dataset import load_dataset
from stability_nav.estimator.labels.windows import make_windows
from stability_nav.estimator.runtime import StabilityEstimator, default_weights_path, load_default
from stability_nav.io.readers import read_recording
from stability_nav.marker import MarkerSpec
from stability_nav.parallel import run_tasks
from stability_nav.terrain import TERRAIN_CLASSES

HERE = Path(__file__).resolve().parent
DRIVE_CELLS = (
    ("pavement", 0.5),
    ("pavement", 1.0),
    ("pavement", 1.5),
    ("grass", 1.0),
    ("dirt", 1.0),
    ("dirt_rocks", 1.0),
)
YAW_RATES = (0.0, 0.25, 0.5)
TERRAINS = ("pavement", "grass", "dirt", "dirt_rocks")
PATHS = {
    "straight": PathSpec(),
    "arc0.25": PathSpec("arc", yaw_rate_radps=0.25),
    "arc0.50": PathSpec("arc", yaw_rate_radps=0.5),
    "slalom0.50": PathSpec("slalom", yaw_rate_radps=0.5),
}
BANDS = ((0.0, 0.1), (0.1, 0.3), (0.3, np.inf))
PHYSICS = ("ltr_abs_mean", "ssm_p5_m", "accel_z_rms")


# ---------------------------------------------------------------------------------------------- 1. turning table


@dataclass(frozen=True)
class DriveTask:
    terrain: str
    speed_mps: float
    yaw_rate_radps: float
    seed: int = 3
    duration_s: float = 12.0

    def __str__(self) -> str:
        return f"{self.terrain} {self.speed_mps:g} m/s {self.yaw_rate_radps:g} rad/s"


#: A window counts as over a pothole when a wheel centre passes this far (m) below the surface's median height.
POTHOLE_DEPTH_M = 0.01


def drive_windows(task: DriveTask) -> dict[str, np.ndarray]:
    """One constant-command drive: ``X`` (N, 8, 200) windows (odometry velocity) and ``dip_m`` (N,), the lowest
    surface height (m, relative to the surface's median) under the four wheel centres during each window, read
    from the drive's own height field along the odometry poses (the ground truth of a pothole under a wheel)."""
    cfg = DriveConfig.constant(
        TERRAIN_CLASSES[task.terrain], task.speed_mps, task.yaw_rate_radps, task.duration_s, seed=task.seed
    )
    sink = run_drive(cfg)
    w = make_windows(sink.recording(), velocity_source="odom")
    with RobotSim(cfg.world(), seed=(cfg.seed, cfg.run), start_xy_m=cfg.arena_center_m) as sim:
        hf = sim.heightfield  # the surface run_drive drove on: same world, same seed
    dip = wheel_dips(hf, cfg.world().robot, sink.odom_t, sink.odom_pos, sink.odom_quat, w.t_start_ns, w.t_end_ns)
    return {"X": w.X, "dip_m": dip}


def wheel_dips(hf, robot, t_ns: np.ndarray, pos: np.ndarray, quat_xyzw: np.ndarray, t_start_ns, t_end_ns) -> np.ndarray:
    """(N,) lowest surface height (m, relative to the surface's median) under the four wheel centres of ``robot``
    between each window's ``t_start_ns`` and ``t_end_ns``, from the poses (m, quaternion x, y, z, w) at ``t_ns``."""
    yaw = Rotation.from_quat(np.asarray(quat_xyzw, np.float64)).as_euler("ZYX")[:, 0]
    c, s = np.cos(yaw), np.sin(yaw)
    pos = np.asarray(pos, np.float64)
    heights = [
        hf.height_at(pos[:, 0] + dx * c - dy * s, pos[:, 1] + dx * s + dy * c)
        for _, dx, dy, _ in robot.wheel_positions_m()
    ]
    under = np.min(heights, axis=0) - float(np.median(hf.heights_m))
    t = np.asarray(t_ns, np.int64)
    lo = np.searchsorted(t, np.asarray(t_start_ns, np.int64), "left")
    hi = np.searchsorted(t, np.asarray(t_end_ns, np.int64), "right")
    return np.array([under[a:b].min() if b > a else np.nan for a, b in zip(lo, hi, strict=True)])


def without_mean_yaw(X: np.ndarray) -> np.ndarray:
    """Windows with each one's mean gyro z taken off its gyro z channel."""
    out = np.array(X, np.float32, copy=True)
    out[:, 2, :] -= out[:, 2, :].mean(axis=1, keepdims=True)
    return out


def turning_table(estimator: StabilityEstimator, jobs: int = 1, cells=DRIVE_CELLS, yaw_rates=YAW_RATES) -> list:
    """Mean predicted instability per (terrain, speed, yaw rate) cell, raw and with the mean gyro z removed."""
    tasks = [DriveTask(t, v, w) for t, v in cells for w in yaw_rates]
    results = run_tasks(drive_windows, tasks, jobs=jobs, desc="drives", unit="drive", catch=())
    rows = []
    for task, r in zip(tasks, results, strict=True):
        X, pothole = r.value["X"], r.value["dip_m"] < -POTHOLE_DEPTH_M
        pred = estimator.predict(X)
        rows.append(
            {
                "terrain": task.terrain,
                "speed_mps": task.speed_mps,
                "yaw_rate_radps": task.yaw_rate_radps,
                "windows": int(len(X)),
                "measured_yaw_rate_radps": float(X[:, 2, :].mean()),
                "mean_prediction": float(pred.mean()),
                "mean_prediction_yaw_removed": float(estimator.predict(without_mean_yaw(X)).mean()),
                "pothole_windows": int(pothole.sum()),
                "mean_prediction_clear": float(pred[~pothole].mean()) if (~pothole).any() else None,
                "mean_prediction_pothole": float(pred[pothole].mean()) if pothole.any() else None,
            }
        )
    return rows


# ------------------------------------------------------------------------------------- 4. potholes and the label


@dataclass(frozen=True)
class PotholeTask:
    """One recorded pavement trial of a dataset: its bag folder, its config and its windows' stamps."""

    bag: str
    config: TrialConfig
    t_start_ns: np.ndarray
    t_end_ns: np.ndarray

    def __str__(self) -> str:
        return self.config.trial_id


def trial_dips(task: PotholeTask) -> np.ndarray:
    """(N,) wheel dips (m) of the task's windows, from the bag's odometry and the trial's own height field."""
    rec = read_recording(task.bag)
    odom = rec.odom
    cfg = replace(task.config, render=False)
    with cfg.sim() as sim:
        hf = sim.heightfield
    quat = np.asarray(odom.orientation, np.float64)
    return wheel_dips(hf, cfg.robot, odom.t_ns, odom.position, quat, task.t_start_ns, task.t_end_ns)


def pothole_table(work: Path, estimator: StabilityEstimator, jobs: int = 1) -> list[dict]:
    """Pavement windows of the default estimator's datasets in ``work`` (``experiments/default_estimator``:
    training grids on seed 0, test grids on seed 1), split by whether a wheel passed over a pothole: the
    compensated label and the prediction of each part, per dataset, path kind and speed."""
    grids = _default_grids()
    rows = []
    for name, grid in grids.items():
        path = work / f"{name}.npz"
        if not path.is_file():
            continue
        data = load_dataset(path)
        configs = {c.trial_id: c for c in grid.trials() if c.terrain.name == "pavement"}
        pav = np.flatnonzero(data.terrain == "pavement")
        ids = sorted(set(data.run_id[pav]) & set(configs))
        tasks = []
        for tid in ids:
            m = pav[data.run_id[pav] == tid]
            tasks.append(PotholeTask(str(work / name / tid), configs[tid], data.t_start_ns[m], data.t_end_ns[m]))
        dips = run_tasks(trial_dips, tasks, jobs=jobs, desc=f"{name} pavement trials", unit="trial", catch=())
        idx = np.concatenate([pav[data.run_id[pav] == t] for t in ids])
        dip = np.concatenate([r.value for r in dips])
        y, pred = data.y[idx], estimator.predict(data.X[idx])
        curved = np.array([is_curved_trial_id(r) for r in data.run_id[idx]])
        hole = dip < -POTHOLE_DEPTH_M
        for kind, km in (("straight", ~curved), ("curved", curved)):
            for v in sorted(set(data.speed[idx][km])):
                m = km & (data.speed[idx] == v)
                row = {"dataset": name, "paths": kind, "speed_mps": float(v), "windows": int(m.sum())}
                for part, pm in (("clear", m & ~hole), ("pothole", m & hole)):
                    row[f"{part}_windows"] = int(pm.sum())
                    row[f"{part}_label"] = float(y[pm].mean()) if pm.any() else None
                    row[f"{part}_prediction"] = float(pred[pm].mean()) if pm.any() else None
                rows.append(row)
    return rows


def _default_grids() -> dict:
    """The grids of ``experiments/default_estimator/run.py`` at its defaults, by dataset name."""
    spec = importlib.util.spec_from_file_location("default_estimator_run", HERE.parent / "default_estimator" / "run.py")
    module = sys.modules.setdefault(spec.name, importlib.util.module_from_spec(spec))
    spec.loader.exec_module(module)
    g = module.grids(argparse.Namespace(runs=28, curved_runs=2, test_runs=1))
    return {"straight": g.straight, "curved": g.curved, "test_curved": g.test_curved}


def _pothole_label_lines(rows: list[dict]) -> list[str]:
    if not rows:
        return []
    lines = [
        "## 4. Potholes and the label (camera, compensated C3)",
        "",
        "Pavement windows of the shipped default's own data (`experiments/default_estimator`: training grids on "
        "seed 0, held-out curved test grid on seed 1), split as above by whether a wheel passed over a pothole "
        f"(deeper than {POTHOLE_DEPTH_M * 100:g} cm; each trial's height field rebuilt from its config, the wheel "
        "track from the bag's odometry). Label: the camera's steering-compensated C3 / C3_max; prediction: the "
        "shipped default (it trained on the seed-0 grids, not on the test grid).",
        "",
        "| data | paths | speed (m/s) | windows | clear: windows | label | prediction | over a pothole: windows | "
        "label | prediction |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['dataset']} | {r['paths']} | {r['speed_mps']:g} | {r['windows']} | {r['clear_windows']} | "
            f"{_f(r['clear_label'])} | {_f(r['clear_prediction'])} | {r['pothole_windows']} | "
            f"{_f(r['pothole_label'])} | {_f(r['pothole_prediction'])} |"
        )
    return lines


# ------------------------------------------------------------------------------------------- 2./3. curved trials


@dataclass(frozen=True)
class TrialTask:
    terrain: str
    speed_mps: float
    path: str
    run: int
    seed: int = 0

    def __str__(self) -> str:
        return f"{self.terrain} {self.speed_mps:g} m/s {self.path} r{self.run}"

    def config(self) -> TrialConfig:
        return TrialConfig(
            TERRAIN_CLASSES[self.terrain],
            speed_mps=self.speed_mps,
            seed=self.seed,
            run=self.run,
            marker=MarkerSpec(distance_m=8.0),
            camera=CameraSpec(width=424, height=240),
            path=PATHS[self.path],
        )


class MeterLog:
    """``after_step`` hook: the stability metrics on every IMU stamp."""

    def __init__(self) -> None:
        self.meter: StabilityMeter | None = None
        self.t_ns: list[int] = []
        self.rows: list[tuple[float, float]] = []

    def __call__(self, sim) -> None:
        if sim.n_steps % sim.sensor_every["imu"]:
            return
        if self.meter is None:
            self.meter = StabilityMeter(sim.model, sim.world.robot)
        m = self.meter(sim.data)
        self.t_ns.append(sim.t_ns)
        self.rows.append((m.ltr, m.ssm_m))


def window_physics(log: MeterLog, t_start: np.ndarray, t_end: np.ndarray) -> dict[str, np.ndarray]:
    """Mean |LTR| and 5th-percentile SSM of each window ``[t_start, t_end]`` from the logged samples."""
    t, v = np.asarray(log.t_ns, np.int64), np.asarray(log.rows, np.float64)
    lo, hi = np.searchsorted(t, t_start, "left"), np.searchsorted(t, t_end, "right")
    ltr = np.array([np.abs(v[a:b, 0]).mean() if b > a else np.nan for a, b in zip(lo, hi, strict=True)])
    ssm = np.array([np.percentile(v[a:b, 1], 5) if b > a else np.nan for a, b in zip(lo, hi, strict=True)])
    return {"ltr_abs_mean": ltr, "ssm_p5_m": ssm}


def curved_trial(task: TrialTask, folder: str) -> dict:
    """Per moving window of one trial: |mean gyro z|, both C3, physics metrics."""
    cfg, log = task.config(), MeterLog()
    bag, summary = record_trial(cfg, Path(folder) / f"{task.terrain}_{task.speed_mps:g}", after_step=log)
    rec = read_recording(bag)
    W = make_windows(rec, velocity_source="odom")
    t0 = int(rec.imu.t_ns[0])
    moving = (W.t_start_ns >= t0 + int(summary.drive_start_s * 1e9)) & (W.speed >= 0.5 * task.speed_mps)
    W = W.subset(moving)
    out = {"yaw_rate_abs": np.abs(W.yaw_rate), **window_physics(log, W.t_start_ns, W.t_end_ns)}
    az = W.X[:, 5, :].astype(np.float64)
    out["accel_z_rms"] = np.sqrt(((az - az.mean(axis=1, keepdims=True)) ** 2).mean(axis=1))
    for method in ("paper", "compensated"):
        out[f"c3_{method}"] = window_labels(label_recording(rec, c3=method), W.t_start_ns, W.t_end_ns).c3
    return {k: np.asarray(v, np.float64).tolist() for k, v in out.items()}


def curved_windows(runs: int, speeds, jobs: int, folder: str) -> list[dict]:
    tasks = [TrialTask(t, v, p, r) for t in TERRAINS for v in speeds for p in PATHS for r in range(runs)]
    results = run_tasks(partial(curved_trial, folder=folder), tasks, jobs=jobs, desc="trials", unit="trial")
    out = []
    for task, r in zip(tasks, results, strict=True):
        entry = {"terrain": task.terrain, "speed_mps": task.speed_mps, "path": task.path, "run": task.run}
        out.append({**entry, **(r.value if r.ok else {"error": str(r.error)})})
    return out


def _pooled(trials: list[dict], keep) -> dict[str, np.ndarray]:
    keys = ("yaw_rate_abs", "c3_paper", "c3_compensated", *PHYSICS)
    chosen = [t for t in trials if "error" not in t and keep(t)]
    return {k: np.asarray(sum((t[k] for t in chosen), []), np.float64) for k in keys}


def band_table(trials: list[dict], c3_max: float | None) -> list[dict]:
    rows = []
    for terrain in TERRAINS:
        for speed in sorted({t["speed_mps"] for t in trials}):
            w = _pooled(trials, lambda t, a=terrain, b=speed: t["terrain"] == a and t["speed_mps"] == b)
            for lo, hi in BANDS:
                band = (w["yaw_rate_abs"] >= lo) & (w["yaw_rate_abs"] < hi)
                sel = band & np.isfinite(w["c3_compensated"]) & np.isfinite(w["c3_paper"])
                paper, comp = w["c3_paper"][sel], w["c3_compensated"][sel]
                rows.append(
                    {
                        "terrain": terrain,
                        "speed_mps": speed,
                        "band_radps": [lo, None if np.isinf(hi) else hi],
                        "moving_windows": int(band.sum()),
                        "windows": int(sel.sum()),
                        "mean_c3_paper": float(paper.mean()) if sel.any() else None,
                        "mean_c3_compensated": float(comp.mean()) if sel.any() else None,
                        "mean_c3_compensated_norm": float(comp.mean() / c3_max) if sel.any() and c3_max else None,
                    }
                )
    return rows


def _corr(x: np.ndarray, y: np.ndarray) -> tuple[float | None, float | None]:
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or x[ok].std() == 0 or y[ok].std() == 0:
        return None, None
    return float(spearmanr(x[ok], y[ok]).statistic), float(pearsonr(x[ok], y[ok]).statistic)


def physics_table(trials: list[dict]) -> list[dict]:
    """Correlations per terrain: all speeds pooled (``speed_mps`` None), then each speed alone."""
    rows = []
    speeds = sorted({t["speed_mps"] for t in trials})
    for terrain in TERRAINS:
        for speed in [None, *speeds] if len(speeds) > 1 else [None]:
            w = _pooled(trials, lambda t, a=terrain, b=speed: t["terrain"] == a and b in (None, t["speed_mps"]))
            row = {"terrain": terrain, "speed_mps": speed, "windows": int(np.isfinite(w["c3_compensated"]).sum())}
            for name in PHYSICS:
                row[name] = dict(zip(("spearman", "pearson"), _corr(w["c3_compensated"], w[name]), strict=True))
                row[f"{name}_mean"] = float(np.nanmean(w[name])) if len(w[name]) else None
            rows.append(row)
    return rows


# -------------------------------------------------------------------------------------------------------- page


def _f(x, digits: int = 3) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def _band(b) -> str:
    lo, hi = b
    return f">= {lo:g}" if hi is None else (f"< {hi:g}" if lo == 0 else f"{lo:g}-{hi:g}")


def _turning_lines(rows: list[dict]) -> list[str]:
    lines = [
        "## 1. Predicted instability while holding one command",
        "",
        "Free drives of 12 s (seed 3, 1 s standstill first), one constant (v, omega) command, every window of "
        "8 x 200 (stride 100) with the odometry velocity; mean score over the windows. Right: the same windows "
        "with each window's mean gyro z subtracted from its gyro z channel. The arena holds the whole track "
        "(`DriveConfig.constant`), so the command never changes; last columns: mean gyro z over the windows "
        "(rad/s; a skid-steer turns less than commanded, the standstill second included).",
        "",
        "| terrain | speed (m/s) | "
        + " | ".join(f"omega {w:g}" for w in YAW_RATES)
        + " | "
        + " | ".join(f"omega {w:g}, mean gyro z removed" for w in YAW_RATES)
        + " | "
        + " | ".join(f"measured gyro z at omega {w:g}" for w in YAW_RATES[1:])
        + " |",
        "|---|---|" + "---|" * (3 * len(YAW_RATES) - 1),
    ]
    cells = sorted({(r["terrain"], r["speed_mps"]) for r in rows}, key=lambda c: (TERRAINS.index(c[0]), c[1]))
    for terrain, speed in cells:
        by_w = {r["yaw_rate_radps"]: r for r in rows if r["terrain"] == terrain and r["speed_mps"] == speed}
        raw = [_f(by_w[w]["mean_prediction"]) if w in by_w else "n/a" for w in YAW_RATES]
        flat = [_f(by_w[w]["mean_prediction_yaw_removed"]) if w in by_w else "n/a" for w in YAW_RATES]
        yaw = [_f(by_w[w]["measured_yaw_rate_radps"]) if w in by_w else "n/a" for w in YAW_RATES[1:]]
        lines.append(f"| {terrain} | {speed:g} | " + " | ".join(raw + flat + yaw) + " |")
    return lines + _pothole_lines(rows, cells)


def _pothole_lines(rows: list[dict], cells: list[tuple[str, float]]) -> list[str]:
    """The same windows split by whether a wheel passed over a pothole (the drive's height field)."""
    if not all("pothole_windows" in r for r in rows):
        return []
    lines = [
        "",
        "The same windows split by the ground under the wheels: a window is over a pothole when a wheel centre "
        f"passes more than {POTHOLE_DEPTH_M * 100:g} cm below the surface's median height during it (the drive's "
        "own height field along the odometry poses; potholed pavement has pits of ASTM D6433 sizes, the other "
        "classes are rough everywhere, so there the split only marks their deepest dips). Per omega: windows over "
        "a pothole / all, mean prediction over the windows clear of potholes, and over the windows over one.",
        "",
        "| terrain | speed (m/s) | "
        + " | ".join(f"omega {w:g}: pothole windows | clear | over a pothole" for w in YAW_RATES)
        + " |",
        "|---|---|" + "---|" * (3 * len(YAW_RATES)),
    ]
    for terrain, speed in cells:
        by_w = {r["yaw_rate_radps"]: r for r in rows if r["terrain"] == terrain and r["speed_mps"] == speed}
        parts = []
        for w in YAW_RATES:
            r = by_w.get(w)
            if r is None:
                parts += ["n/a"] * 3
                continue
            parts += [
                f"{r['pothole_windows']} / {r['windows']}",
                _f(r["mean_prediction_clear"]),
                _f(r["mean_prediction_pothole"]),
            ]
        lines.append(f"| {terrain} | {speed:g} | " + " | ".join(parts) + " |")
    return lines


def _band_lines(rows: list[dict], res: dict) -> list[str]:
    lines = [
        "",
        "## 2. Ground truth by |yaw rate| band (curved trials)",
        "",
        f"Trials: {', '.join(PATHS)} ({res['runs']} run(s) each, seed 0, 424x240, straight marker 8 m ahead); "
        "windows (200 IMU samples, stride 100) starting after the drive starts with mean odometry speed at least "
        "half the commanded speed, labelled windows only (coverage >= 80 %), binned by |mean window gyro z| "
        f"(rad/s). Normalised: compensated C3 / C3_max of the estimator ({_f(res['c3_max'], 2)}).",
        "",
        "| terrain | speed (m/s) | abs. yaw rate band (rad/s) | moving windows | labelled | mean C3 paper | "
        "mean C3 compensated | compensated / C3_max |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['terrain']} | {r['speed_mps']:g} | {_band(r['band_radps'])} | {r['moving_windows']} | "
            f"{r['windows']} | "
            f"{_f(r['mean_c3_paper'], 2)} | {_f(r['mean_c3_compensated'], 2)} | {_f(r['mean_c3_compensated_norm'])} |"
        )
    return lines


def _physics_lines(rows: list[dict]) -> list[str]:
    lines = [
        "",
        "## 3. Compensated C3 against the contact physics (same windows)",
        "",
        "Per window: mean |LTR|, 5th percentile of the SSM (m), RMS of accel z less its window mean (m/s^2); "
        "StabilityMeter on every IMU stamp. Spearman rho / Pearson r of the compensated C3 with each, all windows "
        "of the terrain (and speed) pooled; the metric's mean in brackets; rows of all speeds mix the speed "
        "effect in. The SSM drops to about 0 or below while a tyre is unloaded (three support points, or two), "
        "so its 5th percentile reads wheel lift. n/a: the compensated C3 is the same (0) in every window.",
        "",
        "| terrain | speed (m/s) | windows | " + " | ".join(f"{n} (rho / r)" for n in PHYSICS) + " |",
        "|---|---|---|" + "---|" * len(PHYSICS),
    ]
    for r in rows:
        cells = [f"{_f(r[n]['spearman'], 2)} / {_f(r[n]['pearson'], 2)} ({_f(r[f'{n}_mean'])})" for n in PHYSICS]
        speed = "all" if r.get("speed_mps") is None else f"{r['speed_mps']:g}"
        lines.append(f"| {r['terrain']} | {speed} | {r['windows']} | " + " | ".join(cells) + " |")
    return lines


def write_page(res: dict) -> str:
    lines = [
        f"# Turning and the stability label — world: default (16.7 ms exposure, potholed pavement); "
        f"estimator: {res['estimator']}; command: `{res['command']}`",
        "",
    ]
    if res.get("trials_from"):
        lines += [f"Curved-trial windows (parts 2 and 3) as recorded by `{res['trials_from']}`.", ""]
    lines += _turning_lines(res["turning"])
    if res.get("bands") is not None:
        lines += _band_lines(res["bands"], res)
    if res.get("physics") is not None:
        lines += _physics_lines(res["physics"])
    if res.get("potholes"):
        lines += ["", *_pothole_label_lines(res["potholes"])]
    failed = [t for t in res.get("trials", []) if "error" in t]
    if failed:
        lines += [
            "",
            "Failed trials: " + "; ".join(f"{t['terrain']} {t['path']} r{t['run']}: {t['error']}" for t in failed),
        ]
    return "\n".join(lines) + "\n"


def _estimator(path: str | None) -> tuple[StabilityEstimator, str]:
    if path is None:
        weights = default_weights_path()
        return load_default(num_threads=1), f"the shipped default (estimator/weights/{weights.name})"
    return StabilityEstimator.from_checkpoint(path, num_threads=1), f"`{path}`"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2, help="Runs per curved-trial cell.")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--estimator", default=None, help="Checkpoint to measure (default: the shipped one).")
    ap.add_argument("--speeds", type=float, nargs="+", default=[0.5, 1.0, 1.5], help="Curved-trial speeds (m/s).")
    ap.add_argument(
        "--table-only",
        action="store_true",
        help="Only the turning table (part 1); the curved-trial windows already in --out's results.json are kept.",
    )
    ap.add_argument("--page-only", action="store_true", help="Rewrite results.md from --out's results.json.")
    ap.add_argument(
        "--pothole-data",
        type=Path,
        default=None,
        help="Work folder of experiments/default_estimator (its datasets and bags) for part 4; default: the stored "
        "part 4 is kept",
    )
    args = ap.parse_args(argv)
    if args.page_only:
        res = json.loads((args.out / "results.json").read_text())
        if "trials" in res:  # the tables from the stored windows
            res["bands"], res["physics"] = band_table(res["trials"], res["c3_max"]), physics_table(res["trials"])
            _write_results(args.out, res)
        (args.out / "results.md").write_text(write_page(res))
        return
    given = sys.argv[1:] if argv is None else argv
    estimator, name = _estimator(args.estimator)
    res = {
        "command": ("MUJOCO_GL=egl python experiments/turning/run.py " + shlex.join(given)).strip(),
        "estimator": name,
        "c3_max": estimator.c3_max,
        "runs": args.runs,
        "turning": turning_table(estimator, args.jobs),
    }
    stored = args.out / "results.json"
    old = json.loads(stored.read_text()) if stored.is_file() else {}
    if args.table_only and "trials" in old:
        res["trials"], res["runs"] = old["trials"], old["runs"]  # the labels do not depend on the estimator
        res["trials_from"] = old.get("trials_from") or old["command"]
    elif not args.table_only:
        with tempfile.TemporaryDirectory() as tmp:
            res["trials"] = curved_windows(args.runs, args.speeds, args.jobs, tmp)
    if "trials" in res:
        res["bands"] = band_table(res["trials"], estimator.c3_max)
        res["physics"] = physics_table(res["trials"])
    if args.pothole_data is not None:
        res["potholes"] = pothole_table(args.pothole_data, estimator, args.jobs)
    elif old.get("potholes") and old.get("estimator") == name:
        res["potholes"] = old["potholes"]
    args.out.mkdir(parents=True, exist_ok=True)
    _write_results(args.out, res)
    (args.out / "results.md").write_text(write_page(res))
    print((args.out / "results.md").read_text())


def _write_results(out: Path, res: dict) -> None:
    """``results.json``: the tables indented, the per-window records one per line."""
    head = {k: v for k, v in res.items() if k != "trials"}
    text = json.dumps(head, indent=1)
    if "trials" in res:
        rows = ",\n  ".join(json.dumps(t, separators=(",", ":")) for t in res["trials"])
        text = text[:-2] + ',\n "trials": [\n  ' + rows + "\n ]\n}"
    (out / "results.json").write_text(text + "\n")


if __name__ == "__main__":
    main()
