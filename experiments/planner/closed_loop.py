"""Closed loop: drive the stability-planned path and the straight full-speed path on the same terrain maps.

For each seeded 30 m map (``generate_terrain_map(seed, 30, 0.1)``): build the cost map from the shipped instability
table, plan with BIT* (R^2, 2 s, OMPL RNG seeded) at the instability threshold, and drive the plan in MuJoCo with
the pure-pursuit tracker of ``stability_nav.planners.closed_loop``; drive the straight start-goal line at 1.5 m/s on
the same realised map. Each drive records its sensors in memory and reports time, the shipped estimator's
predicted instability over its windows, camera C3 (ArUco board 3 m behind the goal, 424 x 240 at 60 Hz) and the
physics metrics at 10 Hz.

    MUJOCO_GL=egl python experiments/planner/closed_loop.py            # seeds 0 1 2, threshold 0.1, camera on

Writes ``closed_loop_results.md``, ``closed_loop_results.json`` and ``closed_loop.png`` beside this file (or
``--out``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

#: Summary columns of the results table: (key in DriveResult.summary(), header, format).
COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("time_to_goal_s", "time s", "{:.1f}"),
    ("planned_time_s", "planned s", "{:.1f}"),
    ("path_length_m", "length m", "{:.1f}"),
    ("predicted_mean", "pred. mean", "{:.3f}"),
    ("predicted_max", "pred. max", "{:.3f}"),
    ("c3_mean", "C3 mean", "{:.2f}"),
    ("c3_max", "C3 max", "{:.1f}"),
    ("c3_norm_mean", "C3/C3max mean", "{:.3f}"),
    ("c3_norm_max", "C3/C3max max", "{:.3f}"),
    ("c3_windows", "C3 win.", "{:d}"),
    ("ssm_p5_m", "SSM p5 m", "{:.3f}"),
    ("ssm_mean_m", "SSM mean m", "{:.3f}"),
    ("fasm_p5_rad", "FASM p5 rad", "{:.3f}"),
    ("fasm_mean_rad", "FASM mean rad", "{:.3f}"),
    ("zmp_p5_m", "ZMP p5 m", "{:.3f}"),
    ("zmp_mean_m", "ZMP mean m", "{:.3f}"),
    ("ltr_abs_p95", "abs LTR p95", "{:.2f}"),
    ("ltr_abs_mean", "abs LTR mean", "{:.3f}"),
    ("lifted_share", "lifted %", "{:.1%}"),
    ("xte_max_m", "xte max m", "{:.2f}"),
)


def _fmt(fmt: str, v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return fmt.format(int(v) if "d}" in fmt else v)


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, np.ndarray):
        return [_clean(float(x)) for x in v.ravel()]
    if isinstance(v, np.floating | np.integer):
        return _clean(v.item())
    return v


def run_map(seed: int, args, table, estimator) -> dict:
    """Plan and drive one map; returns its JSON record (with the driven tracks)."""
    from stability_nav.maps import generate_terrain_map
    from stability_nav.planners.closed_loop import drive_plan, realise_for_drive, straight_plan
    from stability_nav.planners.costmap import StabilityCostmap
    from stability_nav.planners.plan import PlannerConfig, plan

    t0 = time.perf_counter()
    tmap = generate_terrain_map(seed, args.size, 0.1)
    costmap = StabilityCostmap.from_terrain_map(tmap, table)
    cfg = PlannerConfig(planner="bitstar", time_limit_s=float(args.budget))
    planned = plan(costmap, tmap.start, tmap.goal, args.threshold, cfg)
    if not planned.solved:
        raise SystemExit(f"map {seed}: planning failed ({planned.status})")
    straight = straight_plan(costmap, tmap.start, tmap.goal, config=cfg)
    world = realise_for_drive(tmap, camera=args.camera)
    rec = {"seed": seed, "start": list(tmap.start), "goal": list(tmap.goal), "drives": {}}
    for name, p in (("planned", planned), ("straight", straight)):
        d = drive_plan(tmap, p, seed=args.drive_seed, camera=args.camera, estimator=estimator, world=world)
        summary = d.summary()
        print(
            f"map {seed} {name}: {summary['status']} in {summary['time_to_goal_s']:.1f} s "
            f"(planned {p.time_s:.1f}), predicted mean {summary['predicted_mean']:.3f} max "
            f"{summary['predicted_max']:.3f}, C3 mean {summary['c3_mean']:.2f}, wall {d.wall_s:.0f} s",
            flush=True,
        )
        rec["drives"][name] = {
            "plan": {
                "planner": p.planner,
                "threshold": p.threshold,
                "time_s": p.time_s,
                "length_m": p.length_m,
                "instability_integral": p.instability_integral,
                "planning_time_s": p.planning_time_s,
                "waypoints": np.round(p.waypoints, 4).tolist(),
            },
            "summary": {k: _clean(v) for k, v in summary.items()},
            "track": {k: np.round(d.samples[k], 4).tolist() for k in ("t_s", "x", "y", "speed")},
            "windows": {
                "t_s": np.round(d.window_t_s, 3).tolist(),
                "predicted": _clean(np.round(d.predicted, 4)),
                "c3": _clean(np.round(d.c3, 3)),
            },
            "c3_max_checkpoint": d.c3_max,
            "frames": d.n_frames,
            "wall_s": round(d.wall_s, 1),
        }
    rec["wall_s"] = round(time.perf_counter() - t0, 1)
    rec["_tmap"] = tmap
    return rec


def figure(records: list[dict], path: Path, vmax: float) -> None:
    """One panel per map: terrain classes, both driven tracks coloured by measured speed, planned waypoints."""
    from matplotlib import colormaps
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    n = len(records)
    fig = Figure(figsize=(5.2 * n + 1.2, 5.6))
    axes = fig.subplots(1, n, squeeze=False)[0]
    cmap = colormaps["viridis"]
    lc = None
    for ax, rec in zip(axes, records, strict=True):
        tmap = rec["_tmap"]
        ax.imshow(tmap.colours()[tmap.classes], origin="lower", extent=tmap.extent_m, alpha=0.55)
        for name, style in (("planned", "-"), ("straight", "--")):
            dr = rec["drives"][name]
            wp = np.asarray(dr["plan"]["waypoints"])
            ax.plot(wp[:, 0], wp[:, 1], color="k", lw=0.6, ls=":", alpha=0.8)
            xy = np.column_stack([dr["track"]["x"], dr["track"]["y"]])
            segs = np.stack([xy[:-1], xy[1:]], axis=1)
            lc = LineCollection(segs, cmap=cmap, norm=None, linewidths=3.0 if name == "planned" else 2.0)
            lc.set_linestyle(style)
            lc.set_array(np.asarray(dr["track"]["speed"])[:-1])
            lc.set_clim(0, vmax)
            ax.add_collection(lc)
            s = dr["summary"]
            ax.annotate(
                f"{name}: {s['time_to_goal_s']:.1f} s, pred {s['predicted_mean']:.3f}/{s['predicted_max']:.2f}",
                xy=(0.02, 0.97 if name == "planned" else 0.92),
                xycoords="axes fraction",
                fontsize=8,
                va="top",
                bbox={"fc": "white", "alpha": 0.7, "lw": 0},
            )
        (sx, sy, _), (gx, gy, _) = rec["start"], rec["goal"]
        ax.plot([sx], [sy], "o", color="k")
        ax.plot([gx], [gy], "*", color="k", ms=12)
        ax.set_title(f"map seed {rec['seed']}")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    handles = [Patch(color=c, label=name) for name, c in zip(tmap.class_names, tmap.colours(), strict=True)]
    axes[0].legend(handles=handles, loc="lower left", fontsize=7)
    fig.colorbar(lc, ax=list(axes), label="measured forward speed (m/s); solid: planned, dashed: straight 1.5 m/s")
    fig.savefig(path, dpi=110)


def write_md(path: Path, records: list[dict], meta: dict) -> None:
    lines = [
        "# Closed loop: stability-planned path vs. the straight path at full speed",
        "",
        f"`{meta['command']}` on {meta['machine']}, {meta['wall_s'] / 60:.1f} min in all (commit "
        f"`{meta['git_commit'][:10]}`).",
        "",
        f"Maps: `generate_terrain_map(seed, {meta['size_m']:g}, 0.1)`, seeds {meta['seeds']}. Cost map from the "
        f"shipped instability table (`planners/tables/provisional.json`, {meta['table_measured']}); plan: BIT*, R^2, "
        f"{meta['budget_s']:g} s, weight 1, threshold {meta['threshold']:g} (OMPL RNG seed {meta['ompl_seed']}; the "
        "time budget still makes BIT* runs differ slightly: the waypoints driven are in the JSON). Baseline: the "
        "straight start-goal line at 1.5 m/s. Both driven with the pure-pursuit tracker "
        "(`stability_nav.planners.closed_loop.drive_plan`, 10 Hz commands, per-tyre contact class at 100 Hz) on the "
        f"same realised map, sensor-noise seed {meta['drive_seed']}; goal reached within 0.5 m.",
        "",
        "Measures: *pred.* = the shipped estimator over the drive's 8 x 200 windows (stride 100, velocity from the "
        "simulated odometry, as the table was measured). *C3* = the paper's C3 of each window from the label camera "
        f"({meta['camera']}), board 3 m behind the goal; raw sum of distance-scaled circle crossings, and C3/C3max "
        f"with C3max = {meta['c3_max']} of the shipped checkpoint (the estimator's scale); windows with under 80 % "
        "marker coverage get none (*C3 win.* counts the labelled ones: the detour turns the camera away from the "
        "board). Physics at 10 Hz (`stability_nav.envs.metrics`): static stability margin (SSM), force-angle margin "
        "(FASM), ZMP margin, lateral load transfer LTR; 5th percentiles (p5) instead of minima because each margin "
        "falls to 0 (ZMP by construction) whenever a wheel unloads over a bump, which happens on both paths "
        "(minima in the JSON); *lifted %* = samples with fewer than four tyres in contact; *xte* = cross-track "
        "error to the planned path.",
        "",
        "| map | drive | reached | " + " | ".join(h for _, h, _ in COLUMNS) + " |",
        "|---|---|---|" + "---|" * len(COLUMNS),
    ]
    for rec in records:
        for name in ("planned", "straight"):
            s = rec["drives"][name]["summary"]
            cells = [_fmt(f, s.get(k)) for k, _, f in COLUMNS]
            lines.append(f"| {rec['seed']} | {name} | {'yes' if s['reached'] else 'no'} | " + " | ".join(cells) + " |")
    lines += ["", "## Mean over maps", "", "| drive | " + " | ".join(h for _, h, _ in COLUMNS) + " |"]
    lines.append("|---|" + "---|" * len(COLUMNS))
    for name in ("planned", "straight"):
        cells = []
        for k, _, f in COLUMNS:
            vals = [rec["drives"][name]["summary"].get(k) for rec in records]
            vals = [v for v in vals if v is not None and not isinstance(v, str)]
            cells.append(_fmt(f if "d}" not in f else "{:.1f}", float(np.mean(vals)) if vals else None))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "![maps and driven paths](closed_loop.png)", ""]
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="terrain map seeds")
    ap.add_argument("--size", type=float, default=30.0, help="map side (m)")
    ap.add_argument("--threshold", type=float, default=0.1, help="instability threshold of the velocity limit")
    ap.add_argument("--budget", type=float, default=2.0, help="BIT* time budget (s)")
    ap.add_argument("--ompl-seed", type=int, default=1, help="OMPL RNG seed")
    ap.add_argument("--drive-seed", type=int, default=0, help="sensor-noise seed of the drives")
    ap.add_argument("--no-camera", dest="camera", action="store_false", help="skip the camera and C3 (fast)")
    ap.add_argument("--out", type=Path, default=HERE, help="output folder")
    args = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    from ompl import util as ou

    from stability_nav.estimator.runtime import load_default
    from stability_nav.planners.closed_loop import CAMERA_SIZE_PX
    from stability_nav.planners.table import provisional_table

    ou.RNG.setSeed(args.ompl_seed)
    t0 = time.perf_counter()
    table = provisional_table()
    estimator = load_default(num_threads=1)
    records = [run_map(s, args, table, estimator) for s in args.seeds]
    args.out.mkdir(parents=True, exist_ok=True)
    figure(records, args.out / "closed_loop.png", vmax=1.5)
    meta = {
        "command": "python experiments/planner/closed_loop.py " + " ".join(sys.argv[1:]),
        "git_commit": _git_commit(),
        "machine": f"{platform.node()} ({platform.machine()}, {os.cpu_count()} shared cores)",
        "seeds": args.seeds,
        "size_m": args.size,
        "threshold": args.threshold,
        "budget_s": args.budget,
        "ompl_seed": args.ompl_seed,
        "drive_seed": args.drive_seed,
        "camera": f"{CAMERA_SIZE_PX[0]}x{CAMERA_SIZE_PX[1]} at 60 Hz" if args.camera else "off",
        "c3_max": estimator.c3_max,
        "table_measured": table.provenance.get("measured", "measurement time not recorded"),
        "table_provenance": table.provenance,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    write_md(args.out / "closed_loop_results.md", records, meta)
    for rec in records:
        del rec["_tmap"]
    payload = {"meta": meta, "maps": records}
    (args.out / "closed_loop_results.json").write_text(json.dumps(payload, default=_clean) + "\n")
    print(f"wrote {args.out / 'closed_loop_results.md'} ({meta['wall_s'] / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
