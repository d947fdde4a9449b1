"""Planner benchmark: OMPL paths against the grid optimum, planning time, share of time in Python callbacks.

For each map size (50, 100, 200 m squares at 0.1 m) and seed: a generated terrain map, its cost map from the
shipped instability table, the grid-optimal path (scipy Dijkstra, 16- or 8-connected, same exact edge integrals)
and each OMPL planner's path within its time budget. Reports the objective ratio and the travel-time ratio to the
grid optimum, planning times, and the share of planning time spent inside the Python callbacks. For one seed per
size it also runs ``ompl.tools.Benchmark`` and keeps its Planner Arena log.

    OMP_NUM_THREADS=1 python benchmarks/bench_planner.py --sizes 50 100 200 --seeds 0 1 2 3 4

Writes ``benchmarks/results/planner.md``, ``planner.json`` and ``planner_arena_<size>m.log``.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from stability_nav.maps import generate_terrain_map
from stability_nav.planners import DEFAULT_THRESHOLD
from stability_nav.planners.costmap import StabilityCostmap
from stability_nav.planners.field import CostField
from stability_nav.planners.plan import PlannerConfig, plan
from stability_nav.planners.reference import grid_optimal_path
from stability_nav.planners.table import provisional_table

RESULTS = Path(__file__).resolve().parent / "results"

#: Threshold of the recorded results (results/planner.md), deliberately stricter than the library's
#: DEFAULT_THRESHOLD (0.3): lower speed limits on rough cells; ``--threshold`` measures another.
THRESHOLD = 0.1


def _time_at_limit(cf: CostField, xy: np.ndarray) -> float:
    lengths, v, _, _ = cf.polyline_pieces(xy)
    return float(np.sum(lengths / v))


def _case(size: float, seed: int, args) -> tuple[StabilityCostmap, CostField, tuple, tuple]:
    tmap = generate_terrain_map(seed, size_m=size, resolution_m=args.resolution)
    cm = StabilityCostmap.from_terrain_map(tmap, provisional_table())
    cf = CostField.from_costmap(cm, args.threshold, args.weight)
    return cm, cf, tmap.start[:2], tmap.goal[:2]


def run_map(size: float, seed: int, budget: float, args) -> dict:
    cm, cf, start, goal = _case(size, seed, args)
    conn = 16 if size <= args.max_16_size else 8
    grid = grid_optimal_path(cf, start, goal, conn)
    straight = cf.segment_cost(*start, *goal)
    row = {
        "size_m": size,
        "seed": seed,
        "cells": int(np.prod(cf.shape)),
        "grid_connectivity": conn,
        "grid_cost": grid.cost,
        "grid_time_s": _time_at_limit(cf, grid.xy),
        "grid_solve_s": grid.seconds,
        "straight_cost": straight,
        "planners": {},
    }
    for name in args.planners:
        cfg = PlannerConfig(planner=name, time_limit_s=budget, weight=args.weight, simplify_time_s=0.5)
        res = plan(cm, start, goal, args.threshold, cfg)
        cb = res.callbacks
        row["planners"][name] = {
            "solved": res.solved,
            "cost": res.cost if res.solved else None,
            "cost_ratio": res.cost / grid.cost if res.solved else None,
            "time_ratio": res.time_at_limit_s / row["grid_time_s"] if res.solved else None,
            "planning_time_s": res.planning_time_s,
            "callback_s": cb.get("total_s", 0.0),
            "callback_share": cb.get("total_s", 0.0) / max(res.planning_time_s, 1e-9),
            "calls": cb.get("calls", {}),
            "callback_seconds": cb.get("seconds", {}),
            "profile_time_s": res.time_s if res.solved else None,
        }
        print(
            f"{size:.0f} m seed {seed} {name}: ratio "
            f"{row['planners'][name]['cost_ratio'] if res.solved else float('nan'):.3f}, "
            f"callbacks {100 * row['planners'][name]['callback_share']:.0f} % of {res.planning_time_s:.1f} s",
            flush=True,
        )
        gc.collect()
    print(f"{size:.0f} m seed {seed}: grid {conn}-conn cost {grid.cost:.1f} in {grid.seconds:.1f} s", flush=True)
    return row


def planner_arena_log(size: float, seed: int, budget: float, runs: int, args, path: Path) -> None:
    """Run ompl.tools.Benchmark on one map and save its Planner Arena log."""
    from ompl import geometric as og
    from ompl import tools as ot

    from stability_nav.planners.ompl_setup import new_planner, problem

    _, cf, start, goal = _case(size, seed, args)
    with problem(cf, (*start, None), (*goal, None)) as prob:
        ss = og.SimpleSetup(prob.si)
        ss.setStartAndGoalStates(prob.keep[3], prob.keep[4])
        ss.setOptimizationObjective(prob.objective)
        bench = ot.Benchmark(ss, f"stability_costmap_{size:.0f}m_seed{seed}")
        planners = [new_planner(prob.si, name) for name in args.planners]
        for p in planners:
            bench.addPlanner(p)
        bench.benchmark(ot.Request(budget, 8192.0, runs, 0.1, False, False, False))  # no .console files
        bench.saveResultsToFile(str(path))
        del bench, ss, planners
    gc.collect()


def dispatch_overhead(n: int = 20000) -> dict:
    """Per-call cost of OMPL calling a Python callback, beyond the callback's own body (us)."""
    from stability_nav.planners.ompl_setup import problem

    cf = CostField.from_costmap(StabilityCostmap([1.0], np.zeros((1, 100, 100), np.float32), 0.1), DEFAULT_THRESHOLD)
    with problem(cf, (1.0, 1.0, None), (9.0, 9.0, None)) as prob:
        s1, s2 = prob.space.allocState(), prob.space.allocState()
        s1[0], s1[1], s2[0], s2[1] = 1.0, 1.0, 1.3, 1.2
        t = time.perf_counter()
        for _ in range(n):
            prob.si.distance(s1, s2)
        plain = (time.perf_counter() - t) / n
        t = time.perf_counter()
        for _ in range(n):
            prob.objective.motionCostHeuristic(s1, s2)
        via = (time.perf_counter() - t) / n
        body = prob.stats.seconds["motionCostHeuristic"] / n
    gc.collect()
    return {"python_to_cpp_us": 1e6 * plain, "heuristic_call_us": 1e6 * via, "heuristic_body_us": 1e6 * body}


def _fmt(x, spec=".3f") -> str:
    return "–" if x is None else format(x, spec)


def write_report(rows: list[dict], args, wall_s: float, logs: list[str]) -> str:
    lines = [
        "# Planner benchmark: OMPL against the grid optimum",
        "",
        f"`{' '.join(['python', *sys.argv])}` on {platform.node() or 'this machine'} "
        f"({platform.processor() or platform.machine()}, 2 shared cores), {wall_s / 60:.1f} min in all.",
        "",
        f"Maps: `generate_terrain_map(seed, size_m, {args.resolution})`; cost map from the shipped instability table; "
        f"threshold {args.threshold}, weight {args.weight}. Objective = v_top x (time at the cell limits + weight x "
        "integral of r dt) in m. Grid optimum: scipy Dijkstra on the cell graph (16-connected up to "
        f"{args.max_16_size:.0f} m, 8-connected above) with the same exact edge integrals (200 m: 64 M edges, about "
        "3.1 GB peak, 24 s); a continuous path can beat "
        "it slightly (16-connected grids are up to 2.7 % longer than the continuum on uniform ground, 8-connected "
        "8.2 %). Ratios are OMPL / grid (objective; travel time at the limits). OMPL paths are simplified "
        "(validated). Callback share = seconds inside the Python callbacks (state validity, motion validity, "
        "motion cost, heuristic) / planner solve wall time; it excludes the C++-to-Python dispatch itself.",
        "",
        *(
            [
                "Grid optima first computed 8-connected were recomputed 16-connected on the same maps afterwards "
                "(`--report-only --regrid-16`); the planner runs are unchanged.",
                "",
            ]
            if getattr(args, "regridded_16", False)
            else []
        ),
        "## Per map size (mean over seeds; min-max in brackets)",
        "",
        "| size | cells | planner | budget s | solved | cost ratio | time ratio | callback share | grid solve s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for size in args.sizes:
        sub = [r for r in rows if r["size_m"] == size]
        if not sub:
            continue
        for name in args.planners:
            ps = [r["planners"][name] for r in sub]
            ok = [p for p in ps if p["solved"]]
            cr = [p["cost_ratio"] for p in ok]
            tr = [p["time_ratio"] for p in ok]
            share = [p["callback_share"] for p in ps]
            lines.append(
                f"| {size:.0f} m | {sub[0]['cells']:,} | {name} | {args.budgets[args.sizes.index(size)]:g} | "
                f"{len(ok)}/{len(ps)} | "
                + (f"{np.mean(cr):.3f} [{min(cr):.3f}-{max(cr):.3f}] | {np.mean(tr):.3f} | " if ok else "– | – | ")
                + f"{100 * np.mean(share):.0f} % | {np.mean([r['grid_solve_s'] for r in sub]):.1f} |"
            )
    lines += [
        "",
        "## Every run",
        "",
        "| size | seed | grid cost | straight cost | planner | cost | ratio | planning s | callback s | "
        "motionCost calls | heuristic calls |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        for name, p in r["planners"].items():
            lines.append(
                f"| {r['size_m']:.0f} | {r['seed']} | {r['grid_cost']:.1f} | {_fmt(r['straight_cost'], '.1f')} | "
                f"{name} | {_fmt(p['cost'], '.1f')} | {_fmt(p['cost_ratio'])} | {p['planning_time_s']:.2f} | "
                f"{p['callback_s']:.2f} | {p['calls'].get('motionCost', 0)} | "
                f"{p['calls'].get('motionCostHeuristic', 0)} |"
            )
    d = args.dispatch
    lines += [
        "",
        f"Dispatch: a Python call of the C++ distance takes {d['python_to_cpp_us']:.1f} us; calling the objective's "
        f"Python heuristic through the binding {d['heuristic_call_us']:.1f} us, of which {d['heuristic_body_us']:.1f} "
        "us inside its body. The crossings not counted in the callback share cost roughly the difference per call, "
        "so with BIT*'s heuristic counts the real Python-side share is higher than the table says.",
    ]
    lines += ["", "## Planner Arena logs (ompl.tools.Benchmark)", ""] + [f"- `{log}`" for log in logs]
    lines += [
        "",
        "Load them in Planner Arena (plannerarena.org) or with `ompl_benchmark_statistics.py log -d db.sqlite`. "
        "The objective's description reads 'Path Length' there because it subclasses OMPL's path-length "
        "objective (to keep its informed sampler); its values are this objective's.",
        "",
    ]
    return "\n".join(lines)


def regrid_16(rows: list[dict], args) -> None:
    """Recompute 8-connected grid optima 16-connected (same maps) and the planners' ratios to them."""
    for r in rows:
        if r["grid_connectivity"] == 16:
            continue
        _, cf, start, goal = _case(r["size_m"], r["seed"], args)
        grid = grid_optimal_path(cf, start, goal, 16)
        old_time = r["grid_time_s"]
        r.update(grid_cost=grid.cost, grid_time_s=_time_at_limit(cf, grid.xy), grid_solve_s=grid.seconds)
        r["grid_connectivity"] = 16
        for p in r["planners"].values():
            if p["solved"]:
                p["cost_ratio"] = p["cost"] / grid.cost
                p["time_ratio"] = p["time_ratio"] * old_time / r["grid_time_s"]
        print(f"{r['size_m']:.0f} m seed {r['seed']}: 16-connected grid cost {grid.cost:.1f} in {grid.seconds:.1f} s")
        del cf
        gc.collect()
    args.max_16_size = max(r["size_m"] for r in rows)


def report_only(args) -> int:
    """Rewrite planner.md from a finished run's planner.json (measuring the dispatch overhead now)."""
    saved = json.loads((args.out / "planner.json").read_text())
    regrid = args.regrid_16
    for key, value in saved["args"].items():
        setattr(args, key, value)
    if regrid:
        regrid_16(saved["rows"], args)
        saved["args"]["max_16_size"] = args.max_16_size
        saved["args"]["regridded_16"] = args.regridded_16 = True
        (args.out / "planner.json").write_text(json.dumps(saved, indent=1, default=str))
    args.dispatch = dispatch_overhead()
    logs = sorted(str(p.relative_to(Path.cwd())) for p in args.out.glob("planner_arena_*m.log"))
    sys.argv = saved.get("argv", sys.argv)
    report = write_report(saved["rows"], args, saved.get("wall_s", float("nan")), logs)
    (args.out / "planner.md").write_text(report)
    print(report)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=float, nargs="+", default=[50.0, 100.0, 200.0])
    ap.add_argument("--budgets", type=float, nargs="+", default=None, help="planning time per size (s)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--planners", nargs="+", default=["bitstar", "informed_rrtstar"])
    ap.add_argument("--resolution", type=float, default=0.1)
    ap.add_argument(
        "--threshold",
        type=float,
        default=THRESHOLD,
        help=f"instability threshold of the velocity limit (the library's default is {DEFAULT_THRESHOLD:g})",
    )
    ap.add_argument("--weight", type=float, default=1.0)
    ap.add_argument(
        "--max-16-size", type=float, default=200.0, help="largest size with a 16-connected grid (m; 200 m: 3.1 GB)"
    )
    ap.add_argument("--arena-runs", type=int, default=3, help="runs per planner in the Planner Arena log (0: none)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--report-only", action="store_true", help="rewrite planner.md from planner.json")
    ap.add_argument("--regrid-16", action="store_true", help="with --report-only: 16-connected optima everywhere")
    args = ap.parse_args(argv)
    if args.report_only:
        return report_only(args)
    default_budget = {50.0: 2.0, 100.0: 5.0, 200.0: 10.0}
    args.budgets = args.budgets or [default_budget.get(s, 5.0) for s in args.sizes]
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows, logs = [], []
    for size, budget in zip(args.sizes, args.budgets, strict=True):
        for seed in args.seeds:
            rows.append(run_map(size, seed, budget, args))
        if args.arena_runs > 0:
            log = args.out / f"planner_arena_{size:.0f}m.log"
            planner_arena_log(size, args.seeds[0], budget, args.arena_runs, args, log)
            logs.append(str(log.relative_to(args.out.parent.parent)) if log.is_relative_to(Path.cwd()) else str(log))
    wall = time.perf_counter() - t0
    args.dispatch = dispatch_overhead()
    saved_args = {k: v for k, v in vars(args).items() if k not in ("out", "dispatch", "report_only")}
    payload = {"args": saved_args, "rows": rows, "wall_s": wall, "argv": sys.argv}
    (args.out / "planner.json").write_text(json.dumps(payload, indent=1, default=str))
    report = write_report(rows, args, wall, logs)
    (args.out / "planner.md").write_text(report)
    print(report)
    return 0


if __name__ == "__main__":
    code = main()
    # ompl.tools.Benchmark keeps a SpaceInformation <-> Python motion validator cycle alive across the binding,
    # which nanobind reports as "leaked" at interpreter exit; results are written, so skip the finalisation.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
