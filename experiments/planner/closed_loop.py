"""Closed loop: drive the stability-planned path and the straight full-speed path on the same terrain maps.

For each seeded 30 m map (``generate_terrain_map(seed, 30, 0.1)``): build the cost map from the shipped instability
table, plan with BIT* (R^2, 2 s, OMPL RNG seeded) at the instability threshold, and drive the plan in MuJoCo with
the pure-pursuit tracker of ``stability_nav.planners.closed_loop``; drive the straight start-goal line at 1.5 m/s on
the same realised map. Each drive records its sensors in memory and reports time, the shipped estimator's
predicted instability over its windows, camera C3 (ArUco board 3 m behind the goal, 424 x 240 at 60 Hz) and the
physics metrics at 10 Hz.

    MUJOCO_GL=egl python experiments/planner/closed_loop.py            # seeds 0 1 2, threshold 0.1, camera on

Writes ``<name>_results.md``, ``<name>_results.json`` and ``<name>.png`` (``--name``, default ``closed_loop``)
beside this file (or in ``--out``).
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

from stability_nav.io.jsonio import to_jsonable
from stability_nav.planners import DEFAULT_THRESHOLD
from stability_nav.provenance import default_world_text

HERE = Path(__file__).resolve().parent

#: Threshold of the recorded runs (closed_loop_results.*), deliberately stricter than the library's DEFAULT_THRESHOLD
#: (0.3): lower speed limits on rough cells; closed_loop_thr0.3_results.md is the run at the default.
THRESHOLD = 0.1

#: Summary columns of the results table: (key in DriveResult.summary(), header, format).
COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("time_to_goal_s", "time s", "{:.1f}"),
    ("planned_time_s", "planned s", "{:.1f}"),
    ("path_length_m", "length m", "{:.1f}"),
    ("predicted_mean", "pred. mean", "{:.3f}"),
    ("predicted_max", "pred. max", "{:.3f}"),
    ("predicted_mean_straight", "pred. mean straight", "{:.3f}"),
    ("predicted_max_straight", "pred. max straight", "{:.3f}"),
    ("predicted_mean_turning", "pred. mean turning", "{:.3f}"),
    ("turning_windows", "turning win.", "{:d}"),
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
    """``v`` as JSON values, NaN / inf as null (the page's JSON reads them as missing)."""
    return to_jsonable(v, nan="null")


def run_map(seed: int, args, table, estimator) -> dict:
    """Plan and drive one map; returns its JSON record (with the driven tracks)."""
    from stability_nav.estimator.path_labels.table import DriveLabeller
    from stability_nav.maps import generate_terrain_map
    from stability_nav.planners.closed_loop import drive_plan, realise_for_drive, straight_plan
    from stability_nav.planners.costmap import StabilityCostmap
    from stability_nav.planners.plan import PlannerConfig, plan

    t0 = time.perf_counter()
    tmap = generate_terrain_map(seed, args.size, 0.1)
    costmap = StabilityCostmap.from_terrain_map(tmap, table)
    cfg = PlannerConfig(planner="bitstar", time_limit_s=float(args.budget), extra_time_s=30.0)
    planned = plan(costmap, tmap.start, tmap.goal, args.threshold, cfg)
    if not planned.solved:
        raise SystemExit(f"map {seed}: planning failed ({planned.status})")
    straight = straight_plan(costmap, tmap.start, tmap.goal, config=cfg)
    world = realise_for_drive(tmap, camera=args.camera)
    label_fn = DriveLabeller(estimator, camera=args.camera)
    rec = {"seed": seed, "start": list(tmap.start), "goal": list(tmap.goal), "drives": {}}
    for name, p in (("planned", planned), ("straight", straight)):
        d = drive_plan(tmap, p, seed=args.drive_seed, camera=args.camera, label_fn=label_fn, world=world)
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
    fig = Figure(figsize=(4.6 * n + 1.0, 4.8), layout="constrained")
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
    fig.colorbar(lc, ax=list(axes), label="measured forward speed (m/s)")
    fig.suptitle("driven tracks: solid = stability-planned, dashed = straight at 1.5 m/s; dotted = planned waypoints")
    fig.savefig(path, dpi=110)


def _findings(records: list[dict]) -> str:
    """One data-driven paragraph: the planned drive against the straight one, means over maps."""

    def mean(name: str, key: str) -> float:
        vals = [rec["drives"][name]["summary"].get(key) for rec in records]
        vals = [v for v in vals if isinstance(v, int | float) and math.isfinite(v)]
        return float(np.mean(vals)) if vals else float("nan")

    def pair(key: str, fmt: str) -> str:
        return f"{fmt.format(mean('planned', key))} vs {fmt.format(mean('straight', key))}"

    t_p, t_s = mean("planned", "time_to_goal_s"), mean("straight", "time_to_goal_s")
    return (
        f"Mean over the {len(records)} maps, planned vs straight: time to goal {t_p:.1f} vs {t_s:.1f} s "
        f"({t_p / t_s - 1:+.0%}); predicted instability mean {pair('predicted_mean', '{:.3f}')}, max "
        f"{pair('predicted_max', '{:.3f}')}; over straight windows only mean "
        f"{pair('predicted_mean_straight', '{:.3f}')}, max {pair('predicted_max_straight', '{:.3f}')} (the planned "
        f"drives' turning windows average {mean('planned', 'predicted_mean_turning'):.3f}); C3 mean over labelled "
        f"windows {pair('c3_mean', '{:.2f}')}; FASM p5 {pair('fasm_p5_rad', '{:.3f}')} rad; ZMP p5 "
        f"{pair('zmp_p5_m', '{:.3f}')} m; |LTR| p95 {pair('ltr_abs_p95', '{:.2f}')}; lifted "
        f"{pair('lifted_share', '{:.1%}')}."
    )


def write_md(path: Path, records: list[dict], meta: dict, png: str) -> None:
    """The results page; its first line names the world, the estimator and the command."""
    lines = [
        "# Closed loop: stability-planned path vs. the straight path at full speed — world: "
        f"{default_world_text()}; estimator: the shipped default (`estimator/weights/default.pt`; cost map from "
        f"`planners/tables/provisional.json`); command: `{meta['command']}`",
        "",
        f"`{meta['command']}` on {meta['machine']}, {meta['wall_s'] / 60:.1f} min in all (commit "
        f"`{meta['git_commit'][:10]}`).",
        "",
        f"Maps: `generate_terrain_map(seed, {meta['size_m']:g}, 0.1)`, seeds {meta['seeds']}. Cost map from the "
        f"shipped instability table (`planners/tables/provisional.json`, {meta['table_measured']}); plan: BIT*, R^2, "
        f"{meta['budget_s']:g} s, weight 1, threshold {meta['threshold']:g} "
        f"(C3 {meta['threshold'] * meta['c3_max']:.1f} on the checkpoint's scale: the score is C3 / C3max; "
        f"OMPL RNG seed {meta['ompl_seed']}; the "
        "time budget still makes BIT* runs differ slightly: the waypoints driven are in the JSON). Baseline: the "
        "straight start-goal line at 1.5 m/s. Both driven with the pure-pursuit tracker "
        "(`stability_nav.planners.closed_loop.drive_plan`, 10 Hz commands, per-tyre contact class at 100 Hz) on the "
        f"same realised map, sensor-noise seed {meta['drive_seed']}; goal reached within 0.5 m.",
        "",
        "Measures: *pred.* = the shipped estimator over the drive's 8 x 200 windows (stride 100, velocity from the "
        "simulated odometry, as the table was measured); *straight* / *turning* = the windows whose mean yaw rate "
        "magnitude is at most / above 0.1 rad/s (the estimator was trained on straight drives only). *C3* = the "
        f"paper's C3 of each window from the label camera ({meta['camera']}) with the ArUco board 3 m behind the "
        "goal (`C3Labeller`): the raw sum of distance-scaled circle crossings of the marker centre, and C3/C3max "
        f"with C3max = {meta['c3_max']:.2f} of the shipped checkpoint. That checkpoint's C3max comes from 640 x 480 "
        "frames of a 1 m board at most 12 m away on straight trials; here the frames are 424 x 240 (focal length "
        "212 px instead of 383 px, so the same shake moves the marker about half as many pixels) and the board is "
        "2 m at up to 30 m: C3/C3max is therefore not on the estimator's calibrated scale, and only the two drives "
        "of one map compare. Windows with under 80 % of their frames showing the marker get no C3 (*C3 win.* counts "
        "the labelled ones): the detour turns the camera away from the board for most of its length, and C3 also "
        "counts the board's image motion from turning (the planned drives' first windows). Physics at 10 Hz "
        "(`stability_nav.envs.physics_metrics`): static stability margin (SSM), force-angle margin (FASM), ZMP margin, "
        "lateral load transfer LTR; 5th percentiles (p5) instead of minima because each margin falls to 0 (ZMP by "
        "construction) whenever a wheel unloads over a bump, which happens on both paths (minima in the JSON); "
        "*lifted %* = samples with fewer than four tyres in contact; *xte* = cross-track error to the planned path.",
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
    lines += ["", _findings(records), "", f"![maps and driven paths]({png})", ""]
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="terrain map seeds")
    ap.add_argument("--size", type=float, default=30.0, help="map side (m)")
    ap.add_argument(
        "--threshold",
        type=float,
        default=THRESHOLD,
        help=f"instability threshold of the velocity limit (the library's default is {DEFAULT_THRESHOLD:g})",
    )
    ap.add_argument("--budget", type=float, default=2.0, help="BIT* time budget (s)")
    ap.add_argument("--ompl-seed", type=int, default=1, help="OMPL RNG seed")
    ap.add_argument("--drive-seed", type=int, default=0, help="sensor-noise seed of the drives")
    ap.add_argument("--no-camera", dest="camera", action="store_false", help="skip the camera and C3 (fast)")
    ap.add_argument("--out", type=Path, default=HERE, help="output folder")
    ap.add_argument("--name", default="closed_loop", help="output stem: <name>_results.md/.json, <name>.png")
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
    figure(records, args.out / f"{args.name}.png", vmax=1.5)
    meta = {
        "command": " ".join(["python experiments/planner/closed_loop.py", *sys.argv[1:]]),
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
    write_md(args.out / f"{args.name}_results.md", records, meta, f"{args.name}.png")
    for rec in records:
        del rec["_tmap"]
    payload = {"meta": meta, "maps": records}
    (args.out / f"{args.name}_results.json").write_text(json.dumps(payload, default=_clean) + "\n")
    print(f"wrote {args.out / (args.name + '_results.md')} ({meta['wall_s'] / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
