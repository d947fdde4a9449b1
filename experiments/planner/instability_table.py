"""Measure the per-class, per-speed instability table r(class, v) that turns terrain maps into cost maps.

For each terrain class and speed level, simulate straight constant-speed field trials (physics only, no camera),
cut 8 x 200 windows from the cruising part (IMU gyro + accel, body vx, vy from the simulated odometry), and take
the shipped estimator's mean prediction (``stability_nav.planners.table.table_from_windows``).

    python experiments/planner/instability_table.py --runs 2 --out planners/tables/provisional.json

Writes the table JSON with its provenance (estimator, seeds, runs, windows per cell, command).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from stability_nav.planners.table import table_from_windows, windows_from_stream
from stability_nav.terrain import TERRAIN_CLASSES

SPEEDS_MPS = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5)


class ImuOdomSink:
    """Collects IMU and odometry only (duck-typed SensorSink of ``stability_nav.envs.sim``)."""

    def __init__(self) -> None:
        self.imu_t, self.samples, self.odom_t, self.odom_v = [], [], [], []

    def imu(self, t_ns, gyro, accel, quat_xyzw) -> None:
        self.imu_t.append(t_ns)
        self.samples.append(np.concatenate([gyro, accel]))

    def gps(self, *args) -> None:
        pass

    def odom(self, t_ns, pos, quat_xyzw, lin_body, ang_body) -> None:
        self.odom_t.append(t_ns)
        self.odom_v.append(np.asarray(lin_body[:2], dtype=float))

    def image(self, *args) -> None:
        pass

    def stream(self) -> np.ndarray:
        """(T, 8) samples: gyro xyz, accel xyz, body vx, vy (odometry interpolated to the IMU stamps)."""
        t = np.asarray(self.imu_t, dtype=np.float64)
        ot = np.asarray(self.odom_t, dtype=np.float64)
        v = np.asarray(self.odom_v)
        vel = np.stack([np.interp(t, ot, v[:, i]) for i in range(2)], axis=1)
        return np.concatenate([np.asarray(self.samples), vel], axis=1).astype(np.float32)


def cruise_windows(sink: ImuOdomSink, speed: float, stride: int) -> np.ndarray:
    """Windows whose mean forward speed is within 15 % of the commanded speed (drops ramps and stops)."""
    w = windows_from_stream(sink.stream(), stride=stride)
    vx = w[:, 6].mean(axis=1)
    return w[np.abs(vx - speed) < 0.15 * speed]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2, help="trials per class x speed")
    ap.add_argument("--seed", type=int, default=100, help="trial-grid seed (surfaces differ from the training set)")
    ap.add_argument("--stride", type=int, default=50, help="window stride (samples)")
    ap.add_argument("--out", default="planners/tables/provisional.json")
    args = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    from stability_nav.envs.trial import TrialConfig, run_trial

    windows: dict[tuple[str, float], np.ndarray] = {}
    t0 = time.perf_counter()
    for name, spec in TERRAIN_CLASSES.items():
        for v in SPEEDS_MPS:
            parts = []
            for run in range(args.runs):
                sink = ImuOdomSink()
                run_trial(TrialConfig(terrain=spec, speed_mps=v, seed=args.seed, run=run, render=False), sink)
                parts.append(cruise_windows(sink, v, args.stride))
            windows[(name, v)] = np.concatenate(parts)
            print(f"{name} {v:.2f} m/s: {len(windows[(name, v)])} windows ({time.perf_counter() - t0:.0f} s)")
    table = table_from_windows(
        windows,
        data=(
            f"simulated straight trials (stability_nav.envs.trial), physics only, seed {args.seed}, "
            f"{args.runs} runs per cell; velocity channels from simulated odometry; cruise windows only"
        ),
        command="python " + " ".join(sys.argv),
        estimator_weights="stability_nav/estimator/weights/default.pt (load_default)",
    )
    table.save(args.out)
    print(f"wrote {args.out}")
    for i, c in enumerate(table.classes):
        print(c, " ".join(f"{x:.3f}" for x in table.instability[i]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
