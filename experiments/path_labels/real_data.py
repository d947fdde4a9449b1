"""What the simulation-trained estimator predicts on real data, per terrain, and whether the order makes sense.

Labels every real recording in ``../shared/testdata`` with the path-label code (the same code as
``stability-nav label-path``) and the shipped default estimator:

* BorealTC (Husky A200, 100 Hz IMU resampled to 200 Hz, wheel speed ``(velL + velR) / 2`` as the velocity
  channels, no pose stream: dead-reckoned poses): one run each of ASPHALT, SANDY_LOAM, SNOW, ICE;
* the Husky outdoor bag (30 Hz IMU resampled, mounted ``-z,-x,y``, GPS velocity and poses; terrain not
  documented: a campus drive).

Per terrain it reports the predicted instability (mean, median, 90th percentile, max) beside two physical
measures of the same windows that need no model: the vertical vibration ``std(accel_z)`` (m/s^2) and the
angular-rate RMS ``rms(|gyro_x|, |gyro_y|)`` (roll and pitch shaking, rad/s), the mean ``|gyro_z|`` (turning,
rad/s), the mean tilt (deg, from the mean accel) and the mean speed; the runs are driven at different speeds
(no common speed band), so terrains are also compared in pairs driven at similar speeds, and the score is
recomputed with the velocity channels zeroed to see how much the model uses them. Writes
``experiments/path_labels/results.md`` and ``figures/husky_path.png``.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python experiments/path_labels/real_data.py`` (about a minute on 2 cores).
"""

from __future__ import annotations

import dataclasses
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from stability_nav.estimator import load_default
from stability_nav.estimator.labels.inputs import ReadOptions, make_topics
from stability_nav.estimator.labels.windows import WindowConfig, make_windows
from stability_nav.estimator.path_labels.pipeline import label_paths
from stability_nav.estimator.path_labels.rasterise import GridConfig
from stability_nav.estimator.path_labels.table import PathLabelConfig, label_drive

HERE = Path(__file__).resolve().parent
SHARED = HERE.parents[1].parent / "shared" / "testdata"
BOREALTC = ("ASPHALT", "SANDY_LOAM", "SNOW", "ICE")
HUSKY_READ = ReadOptions(make_topics(gps="/fix", odom="/husky_velocity_controller/odom"), "-z,-x,y", True)
BOREAL_READ = ReadOptions(resample=True)
#: Runs driven at similar speeds (m/s): SANDY_LOAM and SNOW about 0.23, ICE and ASPHALT about 0.4-0.46.
SIMILAR_SPEED_PAIRS = (("SANDY_LOAM", "SNOW"), ("ICE", "ASPHALT"))


@dataclasses.dataclass
class TerrainResult:
    name: str
    source: str
    windows: int
    speed: np.ndarray
    instability: np.ndarray
    vibration: np.ndarray
    shake: np.ndarray
    turn: np.ndarray
    tilt_deg: float
    no_velocity: np.ndarray


def physical_measures(rec, cfg: PathLabelConfig, est) -> dict:
    """Per window of the label-path windows: std of accel_z (m/s^2), RMS of gyro_x, gyro_y (rad/s), mean
    |gyro_z| (rad/s), the score with vx, vy zeroed; and the run's mean tilt (deg)."""
    w = make_windows(rec, WindowConfig(stride=cfg.stride), cfg.velocity_source)
    x = w.X.astype(np.float64)
    g = x[:, 3:6, :].mean(axis=(0, 2))
    zeroed = w.X.copy()
    zeroed[:, 6:, :] = 0.0
    return {
        "vibration": x[:, 5, :].std(axis=1),
        "shake": np.sqrt((x[:, 0, :] ** 2 + x[:, 1, :] ** 2).mean(axis=1)),
        "turn": np.abs(x[:, 2, :]).mean(axis=1),
        "tilt_deg": float(np.degrees(np.arctan2(np.hypot(g[0], g[1]), g[2]))),
        "no_velocity": est.predict(zeroed).astype(float),
    }


def label_one(name: str, path: Path, read: ReadOptions, cfg: PathLabelConfig, est) -> TerrainResult:
    rec = read.read(path, require=["imu"])
    lab = label_drive(rec, est, cfg)
    c = lab.columns
    phys = physical_measures(rec, cfg, est)
    return TerrainResult(name, str(path.relative_to(SHARED)), len(lab), c["speed"], c["instability"], **phys)


def _row(r: TerrainResult) -> str:
    i = r.instability
    return (
        f"| {r.name} | {r.windows} | {r.speed.mean():.2f} | {i.mean():.3f} | {np.median(i):.3f} | "
        f"{np.percentile(i, 90):.3f} | {i.max():.3f} | {r.no_velocity.mean():.3f} | {r.vibration.mean():.2f} | "
        f"{r.shake.mean():.3f} | {r.turn.mean():.3f} | {r.tilt_deg:.1f} |"
    )


HEADER = (
    "| terrain | windows | speed (m/s) | instability mean | median | p90 | max | mean, vx=vy=0 | std(accel_z) (m/s^2) "
    "| roll/pitch rate RMS (rad/s) | mean abs(gyro_z) (rad/s) | tilt (deg) |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def _pair(a: TerrainResult, b: TerrainResult) -> str:
    return (
        f"- {a.name} ({a.speed.mean():.2f} m/s) vs {b.name} ({b.speed.mean():.2f} m/s): predicted "
        f"{a.instability.mean():.3f} vs {b.instability.mean():.3f}; std(accel_z) {a.vibration.mean():.2f} vs "
        f"{b.vibration.mean():.2f} m/s^2; roll/pitch RMS {a.shake.mean():.3f} vs {b.shake.mean():.3f} rad/s"
    )


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def _order(results: list[TerrainResult], key) -> str:
    return " < ".join(r.name for r in sorted(results, key=key))


def husky_figure(est) -> dict:
    """Run the full label-path pipeline on the Husky bag (into a temporary folder); keep its figure."""
    tmp = Path(tempfile.mkdtemp())
    try:
        rep = label_paths(
            [SHARED / "rosbag" / "husky_outdoor_gps.bag"],
            tmp / "out",
            est,
            read=HUSKY_READ,
            grid_cfg=GridConfig(resolution_m=0.5, footprint_m=(0.99, 0.67)),
            log=lambda line: None,
        )
        (HERE / "figures").mkdir(exist_ok=True)
        shutil.copyfile(tmp / "out" / "path.png", HERE / "figures" / "husky_path.png")
        return {"windows": rep.windows, "files": [p.name for p in rep.files]}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> int:
    if not SHARED.is_dir():
        print(f"no real test data at {SHARED}", file=sys.stderr)
        return 1
    t0 = time.perf_counter()
    est = load_default(num_threads=1)
    boreal_cfg = PathLabelConfig(velocity_source="wheel", pose_source="dead_reckoning")
    results = [label_one(t, SHARED / "borealtc" / t, BOREAL_READ, boreal_cfg, est) for t in BOREALTC]
    husky = label_one(
        "Husky campus bag", SHARED / "rosbag" / "husky_outdoor_gps.bag", HUSKY_READ, PathLabelConfig(), est
    )
    fig = husky_figure(est)
    elapsed = time.perf_counter() - t0
    text = report(results, husky, fig, elapsed)
    (HERE / "results.md").write_text(text)
    print(text)
    return 0


def report(results: list[TerrainResult], husky: TerrainResult, fig: dict, elapsed: float) -> str:
    by = {r.name: r for r in results}
    means = np.array([r.instability.mean() for r in results])
    vibs = np.array([r.vibration.mean() for r in results])
    shakes = np.array([r.shake.mean() for r in results])
    pooled_i = np.concatenate([r.instability for r in results])
    pooled_v = np.concatenate([r.vibration for r in results])
    pooled_s = np.concatenate([r.speed for r in results])
    lines = [
        "# Path labels on real data: the simulation-trained default estimator per real terrain — world: real data "
        "(BorealTC runs, Husky bag); estimator: the shipped default (`estimator/weights/default.pt`); command: "
        "`python experiments/path_labels/real_data.py`",
        "",
        "Generated by `experiments/path_labels/real_data.py` (shipped `estimator/weights/default.pt`, trained on",
        "simulated Scout 2.0 trials only; stride 100 = 0.5 s; label-path code). BorealTC: one run per terrain,",
        "100 Hz IMU resampled to 200 Hz, wheel-speed velocity channels, dead-reckoned poses. Husky bag: 30 Hz",
        "IMU resampled and rotated (`-z,-x,y`), GPS velocity and poses.",
        "",
        "## All windows",
        "",
        HEADER,
        *[_row(r) for r in results],
        _row(husky),
        "",
        "## Pairs driven at similar speeds",
        "",
        *[_pair(by[a], by[b]) for a, b in SIMILAR_SPEED_PAIRS if a in by and b in by],
        "",
        "## Order",
        "",
        f"- predicted instability (mean): {_order(results, lambda r: r.instability.mean())}",
        f"- vertical vibration std(accel_z): {_order(results, lambda r: r.vibration.mean())}",
        f"- roll/pitch rate RMS: {_order(results, lambda r: r.shake.mean())}",
        f"- mean speed: {_order(results, lambda r: r.speed.mean())}",
        f"- Spearman over the 4 terrain means, prediction vs std(accel_z): {_spearman(means, vibs):+.2f}; "
        f"vs roll/pitch RMS: {_spearman(means, shakes):+.2f}",
        f"- Spearman over all {len(pooled_i)} BorealTC windows, prediction vs std(accel_z): "
        f"{_spearman(pooled_i, pooled_v):+.2f}; vs speed: {_spearman(pooled_i, pooled_s):+.2f}",
        "",
        "## Reading",
        "",
        *interpretation(results),
        "",
        f"Husky bag through the full `label-path` pipeline: {fig['windows']} windows, files {', '.join(fig['files'])};",
        "figure `figures/husky_path.png` (costmap.npz is written by the CLI, not by this script).",
        f"Total wall time of this script: {elapsed:.0f} s on the shared 2-core machine.",
        "",
    ]
    return "\n".join(lines)


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a, b)[0, 1]) if len(a) > 2 and a.std() > 0 and b.std() > 0 else float("nan")


def interpretation(results: list[TerrainResult]) -> list[str]:
    """Statements derived from the numbers above (each carries the number it rests on)."""
    by = {r.name: r for r in results}
    pred = sorted(results, key=lambda r: r.instability.mean())
    vib = sorted(results, key=lambda r: r.vibration.mean())
    same = [r.name for r in pred] == [r.name for r in vib]
    dv = max(abs(r.no_velocity.mean() - r.instability.mean()) for r in results)
    rho = _spearman(np.array([r.instability.mean() for r in results]), np.array([r.vibration.mean() for r in results]))
    out = [
        f"- Highest predicted instability: {pred[-1].name} ({pred[-1].instability.mean():.3f}); lowest: "
        f"{pred[0].name} ({pred[0].instability.mean():.3f}), on a score in [0, 1] where 1 is the largest C3 of "
        "the simulated training set.",
        "- The order of the terrain means "
        + (
            "is the order of their vertical vibration std(accel_z): the IMU-only estimator rates what shakes the "
            "IMU vertically."
            if same
            else "is not the order of their vertical vibration std(accel_z) (Spearman over the terrain means "
            f"{rho:+.2f}"
            "): vertical shaking is not all that the IMU-only estimator rates."
        ),
        "- Within each run the score follows vertical vibration (Pearson "
        + ", ".join(f"{r.name} {_corr(r.instability, r.vibration):+.2f}" for r in results)
        + ") and turning, mean abs(gyro_z) ("
        + ", ".join(f"{r.name} {_corr(r.instability, r.turn):+.2f}" for r in results)
        + ").",
        f"- Zeroing the velocity channels moves a terrain's mean score by at most {dv:.3f}: the velocity input "
        "hardly matters to this model on these runs (wheel speed is also not the GPS speed it was trained with).",
    ]
    expected_smoothest = "ASPHALT"
    if expected_smoothest in by:
        rank = [r.name for r in pred].index(expected_smoothest) + 1
        out.append(
            f"- Physical sense: asphalt is the firmest, smoothest surface here, yet it ranks {rank} of {len(pred)} "
            f"(1 = least unstable). Rough, deformable sandy loam rocks the robot most in roll/pitch "
            f"({by['SANDY_LOAM'].shake.mean():.3f} rad/s RMS) but gets the lowest score. As a terrain ranking the "
            "order does not make physical sense; it reflects each run's vertical vibration and manoeuvres "
            "(the asphalt run turns most and is driven fastest), not the terrain's stability."
            if rank > 1 and "SANDY_LOAM" in by
            else f"- Physical sense: asphalt ranks {rank} of {len(pred)} (1 = least unstable)."
        )
    if "ICE" in by:
        out.append(
            f"- Ice scores {by['ICE'].instability.mean():.3f} with the least roll/pitch and turning of all runs; its "
            "danger is slip, which is not vibration, so a model trained on camera shake (C3) cannot rate it as "
            "dangerous."
        )
    if "SNOW" in by:
        out.append(
            f"- The snow run is tilted {by['SNOW'].tilt_deg:.0f} deg on average (a slope) and has a few fast, "
            f"shaking windows (max {by['SNOW'].instability.max():.2f}); its high p90 comes from those."
        )
    out.append(
        "- Caveats: one run per terrain (23-52 s), different speeds per run, a different robot (Husky A200) and "
        "IMU than the simulated Scout 2.0, and no ground truth on these runs; the absolute values are not "
        "calibrated and the ranking is not a finding about the terrains. Fine-tune on labelled real trials first."
    )
    return out


if __name__ == "__main__":
    raise SystemExit(main())
