"""Benchmark of path labelling: throughput on the real Husky bag.

The bag (``../shared/testdata/rosbag/husky_outdoor_gps.bag``) is a 394.5 s drive: 30 Hz IMU (resampled to
200 Hz and rotated ``-z,-x,y``), 10 Hz odometry, 2.5 Hz GPS. Measured in one process, each stage as the
median of ``--repeats`` runs with the estimator already loaded and its ONNX session built:

1. ``read``: ``read_recording`` (ROS 1 bag parsing, validation, rotation, resampling);
2. ``label_drive``: windows (``make_windows``), pose track, batched ``predict``; and ``predict`` alone;
3. ``build_grid`` (0.25 m cells, 0.99 x 0.67 m footprint) and ``write_outputs`` (parquet, CSV, npz, Nav2,
   figure, meta; staged and renamed);
4. ``label_paths`` end to end (read + label + grid + write);
5. the CLI once, cold, in a fresh process (imports, model load, ONNX export, everything).

Throughput is windows per wall-clock second; the real-time factor is drive time / wall time (> 1 is faster
than real time), at ``--strides`` (100 = the dataset's 0.5 s; 10 = a label every 50 ms). The machine's load
average is recorded (other agents share the 2 CPUs).

Usage: ``OMP_NUM_THREADS=1 python benchmarks/bench_path_labels.py [--repeats 2] [--strides 100,10]
[--out benchmarks/results/path_labels.md]``
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from stability_nav.estimator import load_default
from stability_nav.estimator.labels.inputs import ReadOptions, make_topics
from stability_nav.estimator.labels.windows import WindowConfig, make_windows
from stability_nav.estimator.path_labels.label_files import write_outputs
from stability_nav.estimator.path_labels.pipeline import label_paths
from stability_nav.estimator.path_labels.rasterise import GridConfig, build_grid
from stability_nav.estimator.path_labels.table import PathLabelConfig, concat_columns, label_drive

REPO = Path(__file__).resolve().parents[1]
BAG = REPO.parent / "shared" / "testdata" / "rosbag" / "husky_outdoor_gps.bag"
READ = ReadOptions(make_topics(gps="/fix", odom="/husky_velocity_controller/odom"), "-z,-x,y", True)
GRID = GridConfig(resolution_m=0.25, footprint_m=(0.99, 0.67))
CLI_ARGS = [
    "--gps-topic",
    "/fix",
    "--odom-topic",
    "/husky_velocity_controller/odom",
    "--resample",
    "--imu-to-body=-z,-x,y",
    "--footprint",
    "0.99,0.67",
]


def timed(fn, repeats: int) -> tuple[float, object]:
    """Median wall time (s) of ``repeats`` calls and the last result."""
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def stage_rows(est, stride: int, repeats: int, tmp: Path) -> tuple[list[tuple[str, float, int]], float]:
    """``[(stage, seconds, windows)]`` and the drive duration (s) at one stride."""
    cfg = PathLabelConfig(stride=stride)
    t_read, rec = timed(lambda: READ.read(BAG, require=["imu"]), repeats)
    drive_s = (rec.imu.t_ns[-1] - rec.imu.t_ns[0]) * 1e-9
    windows = make_windows(rec, WindowConfig(stride=stride), "gps")
    t_win, _ = timed(lambda: make_windows(rec, WindowConfig(stride=stride), "gps"), repeats)
    t_pred, _ = timed(lambda: est.predict(windows.X), repeats)
    t_lab, lab = timed(lambda: label_drive(rec, est, cfg), repeats)
    t_grid, grid = timed(lambda: build_grid([lab], GRID), repeats)
    cols = concat_columns([lab])
    out = tmp / f"w{stride}"
    t_write, _ = timed(lambda: write_outputs(out, [lab], cols, grid, {}), repeats)
    shutil.rmtree(out, ignore_errors=True)

    def end_to_end():
        target = tmp / f"e{stride}"
        shutil.rmtree(target, ignore_errors=True)
        return label_paths([BAG], target, est, read=READ, cfg=cfg, grid_cfg=GRID, log=lambda line: None)

    t_all, _ = timed(end_to_end, repeats)
    n = len(lab)
    rows = [
        ("read (bag -> Recording, resample, rotate)", t_read, n),
        ("make_windows", t_win, n),
        ("predict (batched, ONNX)", t_pred, n),
        ("label_drive (windows + poses + predict)", t_lab, n),
        ("build_grid", t_grid, n),
        ("write_outputs", t_write, n),
        ("label_paths end to end (read + label + grid + write)", t_all, n),
    ]
    return rows, drive_s


def cold_cli(tmp: Path) -> float | str:
    """Wall time (s) of one ``stability-nav label-path`` process (stride 100), imports and model load included;
    the last stderr line when it fails."""
    exe = Path(sys.executable).with_name("stability-nav")
    cmd = [str(exe), "label-path", str(BAG), *CLI_ARGS, "--out", str(tmp / "cli")]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    if proc.returncode != 0:
        return (proc.stderr.strip().splitlines() or [f"exit {proc.returncode}"])[-1]
    return time.perf_counter() - t0


def report(results: dict[int, tuple[list, float]], cli_s: float | str, load: tuple, repeats: int) -> str:
    lines = [
        "# Path labelling throughput on the real Husky bag",
        "",
        "Generated by `benchmarks/bench_path_labels.py` on the shared 2-core CPU machine (1 thread, shipped",
        f"default estimator, ONNX back end; median of {repeats} runs per stage, estimator warm).",
        f"Load average before / after: {load[0]:.2f} / {load[1]:.2f} (other agents were running).",
        "",
    ]
    for stride, (rows, drive_s) in results.items():
        lines += [
            f"## Stride {stride} ({stride / 200:.3f} s between windows), drive {drive_s:.1f} s, {rows[0][2]} windows",
            "",
            "| stage | wall (s) | windows/s | real-time factor |",
            "|---|---|---|---|",
        ]
        lines += [f"| {name} | {t:.3f} | {n / t:.0f} | {drive_s / t:.0f}x |" for name, t, n in rows]
        lines.append("")
    rows100, drive100 = results.get(100, next(iter(results.values())))
    cmd = f"`stability-nav label-path husky_outdoor_gps.bag {' '.join(CLI_ARGS)} --out DIR`"
    if isinstance(cli_s, str):
        cold = f"{cmd} failed in this run: {cli_s}"
    else:
        cold = (
            f"{cmd} in a fresh process (imports, model load and ONNX export, read, label, grid, all outputs incl. "
            f"costmap.npz): {cli_s:.1f} s for {rows100[0][2]} windows = {rows100[0][2] / cli_s:.0f} windows/s, "
            f"{drive100 / cli_s:.0f}x real time."
        )
    lines += ["## Cold command line", "", cold, ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--strides", default="100,10")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "path_labels.md")
    args = parser.parse_args(argv)
    if not BAG.is_file():
        print(f"no Husky bag at {BAG}", file=sys.stderr)
        return 1
    load0 = os.getloadavg()[0]
    est = load_default(num_threads=1)
    tmp = Path(tempfile.mkdtemp())
    try:
        est.predict(make_windows(READ.read(BAG, require=["imu"]), WindowConfig(), "gps").X[:8])  # builds ONNX
        results = {}
        for stride in (int(s) for s in args.strides.split(",")):
            results[stride] = stage_rows(est, stride, args.repeats, tmp)
            print(f"stride {stride}: " + "; ".join(f"{name} {t:.2f} s" for name, t, _ in results[stride][0]))
        cli_s = cold_cli(tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    text = report(results, cli_s, (load0, os.getloadavg()[0]), args.repeats)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
