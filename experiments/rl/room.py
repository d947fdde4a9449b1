"""How far below the constant-speed front can a controller get, by choosing its speed alone or its path too?

The RL experiment's goal asks a policy to lie 30 % below the front of GoalSeeker at constant speeds
(``reference.json``, camera C3 at the time to goal). A policy can get there by choosing *where to slow down* on
GoalSeeker's path, or by choosing *another path*. This script measures the room each leaves, on the RL
experiment's world and held-out maps, with the shipped estimator:

1. **Per-class response.** GoalSeeker at the front's five speed fractions on the held-out maps (the oracle
   observation, only to read the class under the robot): the mean predicted instability per 0.1 s step and the
   steps on each terrain class.
2. **The best speed schedule, modelled.** A power law ``cost_c(v) = a_c v^p_c`` per class, fitted to those means,
   and the distance on each class; for each front speed, the per-class speeds that minimise the summed predicted
   instability at the same time to goal (SciPy SLSQP), and how much lower it is than the constant speed's.
3. **Driven with the camera.** :class:`~stability_nav.rl.controllers.ClassSpeedSeeker` (GoalSeeker's steering, a
   speed per class read from the patch's true class ids: an oracle no robot has) at two of those optimal schedules
   and at the plain "slower on the rough band" schedules of :data:`SELECTIVE`, evaluated exactly like the
   references (held-out maps, camera maps, the steering-compensated camera C3): each point against the front,
   driven on the same maps.
4. **Choosing the path too.** The OMPL planner (BIT*, the velocity-limited cost map of each map's true classes and
   the shipped provisional table, :mod:`stability_nav.planners`) at several thresholds, its path tracked in the env
   by pure pursuit (:class:`~stability_nav.planners.closed_loop.PathTracker`, reading the simulator's true pose):
   an oracle of the map, the upper reference of controllers that may leave GoalSeeker's line.
5. **Choosing the path from what the robot senses.**
   :class:`~stability_nav.planners.env_tracking.SensedPlanController` on the sensed observation: every second it
   replans (Dijkstra on the grid) on the near-to-far model's prediction over the elevation the range sensor has
   seen so far, unsensed ground at the model's mean training label per speed level, and tracks the path the same
   way. No class id and no true height: what a robot has. The model (``--near2far``, default
   ``near2far/near2far.pt`` here, with its card) is the closed loop's (``experiments/near_to_far/run.py``: trained
   on sensed drives over generated 30 m maps of seeds 0-11, none of them these maps).

Usage::

    python experiments/rl/room.py --overwrite  # rewrites room.md and room.json here (sections 1-5)
    python experiments/rl/room.py --out /tmp/room --eval-maps 1000 --camera-maps 1000  # a small check

The page's first line names the world, the estimator and the command. Run it again after the shipped default
changes (it reads the shipped estimator and this folder's ``reference.json``).
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from stability_nav.envs.nav_env import RoughTerrainNavEnv
from stability_nav.errors import ConfigError, StabilityNavError
from stability_nav.io.outputs import staged_output
from stability_nav.limits import check_seed
from stability_nav.planners.env_tracking import PlannedPathController, SensedPlanController
from stability_nav.rl.controllers import ClassSpeedSeeker, GoalSeeker
from stability_nav.rl.evaluation import evaluate_controller
from stability_nav.rl.front import speed_front

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


def _rl_experiment():
    """The RL experiment's script (``run.py`` beside this one: its settings, references and C3 label), loaded once
    under a name of its own (its dataclasses look their module up in ``sys.modules``)."""
    name = "stability_nav_rl_experiment"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, HERE / "run.py")
        sys.modules[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules[name])
    return sys.modules[name]


rl_run = _rl_experiment()

#: The front's speed fractions (the GoalSeeker references of ``run.REFERENCES``), fastest first.
FRONT_SPEEDS = tuple(
    spec["speed_fraction"]
    for spec in sorted(rl_run.REFERENCES.values(), key=lambda s: -s.get("speed_fraction", -1))
    if "speed_fraction" in spec
)
#: Class order of a generated map (``stability_nav.maps.generate_terrain_map``).
MAP_CLASSES = ("grass", "pavement", "dirt_rocks", "dirt")
#: Plain selective schedules driven beside the optimal ones: (speed on grass and pavement, speed on the rough
#: band's core and rim).
SELECTIVE = ((1.0, 2.0 / 3.0), (1.0, 0.5), (1.0, 1.0 / 3.0), (5.0 / 6.0, 0.5), (5.0 / 6.0, 1.0 / 3.0))
#: Front speeds whose time to goal the optimal schedule is driven at.
DRIVEN_AT = (2.0 / 3.0, 0.5)
#: Lowest speed fraction the optimiser may choose.
MIN_SPEED = 0.2
#: Velocity-limit thresholds of the planned-path references (the planner's ``threshold``: a speed level is allowed
#: on a cell while its table instability stays at or under it).
PLAN_THRESHOLDS = (0.3, 0.1, 0.05, 0.02)
#: Velocity-limit thresholds of the sensed planner, on the near-to-far model's scale (its mean training label is
#: 0.012 / 0.058 / 0.112 at 0.5 / 1 / 1.5 m/s): from about GoalSeeker's full-speed time to about its half-speed time.
SENSED_THRESHOLDS = (0.2, 0.1, 0.05)
#: OMPL's seed (taken once per process).
OMPL_SEED = 1


def planned(threshold: float, eval_maps: tuple[int, ...], camera_maps: tuple[int, ...], near2far=None) -> dict:
    """:class:`~stability_nav.planners.env_tracking.PlannedPathController` at ``threshold`` on every map (with
    ``near2far``, a near-to-far model: :class:`~stability_nav.planners.env_tracking.SensedPlanController` on the
    sensed observation instead), evaluated like the references: the summaries of the held-out and the camera maps,
    and their episodes."""
    if near2far is None:
        make = functools.partial(PlannedPathController, threshold=threshold)
        kw = env_kwargs()
    else:
        make = functools.partial(SensedPlanController, model=near2far, threshold=threshold)
        kw = env_kwargs("sensed")
    ev = evaluate_controller(None, kw, eval_maps, policy_for_env=make)
    cam = evaluate_controller(None, kw, camera_maps, camera=True, label_fn=rl_run._c3_label(), policy_for_env=make)
    e, c = ev["summary"], cam["summary"]
    return {
        "threshold": threshold,
        **{k: e[k] for k in ("success_rate", "time_to_goal_s", "predicted_instability", "episode_cost")},
        "mean_abs_yaw_rate_radps": e["mean_abs_yaw_rate_radps"],
        "camera_time_to_goal_s": c["time_to_goal_s"],
        "measured_c3": c["measured_c3"],
        "camera_success_rate": c["success_rate"],
        "episodes": {"eval": ev["episodes"], "camera": cam["episodes"]},
    }


def env_kwargs(terrain_obs: str = "oracle") -> dict:
    """The references' env (``run.evaluate_reference``), by default with the oracle observation, which holds the
    class ids."""
    return {
        **rl_run.ENV_KWARGS,
        "map_size_m": rl_run.MAP_SIZE_M,
        "max_episode_seconds": rl_run.EPISODE_S,
        "cost_weight": 0.0,
        "terrain_obs": terrain_obs,
    }


def class_response(maps: tuple[int, ...], speeds: tuple[float, ...] = FRONT_SPEEDS) -> dict:
    """Per speed fraction and class: steps with a scored window and their mean predicted instability."""
    out: dict = {}
    for sp in speeds:
        ctrl, costs = GoalSeeker(speed=sp), defaultdict(list)
        for ms in maps:
            env = RoughTerrainNavEnv(map_seed=int(ms), **env_kwargs())
            obs, _ = env.reset(seed=0)
            done = False
            while not done:
                obs, _, term, trunc, info = env.step(ctrl.predict(obs)[0])
                done = term or trunc
                if info["cost_valid"] and info["terrain_name"]:
                    costs[info["terrain_name"]].append(info["cost"])
            env.close()
        out[f"{sp:.4f}"] = {c: {"steps": len(v), "mean_cost": float(np.mean(v))} for c, v in sorted(costs.items())}
    return out


def fit(response: dict) -> dict:
    """Per class: the power law ``log cost = log a + p log v`` (least squares over the speeds) and its distance
    in steps at full speed (steps x speed, averaged over the speeds)."""
    classes = sorted({c for per in response.values() for c in per})
    out = {}
    for c in classes:
        pts = [(float(sp), per[c]) for sp, per in response.items() if c in per and per[c]["mean_cost"] > 0]
        v = np.array([p[0] for p in pts])
        y = np.array([p[1]["mean_cost"] for p in pts])
        p_exp, log_a = np.polyfit(np.log(v), np.log(y), 1)
        dist = float(np.mean([p[1]["steps"] * p[0] for p in pts]))
        out[c] = {"a": float(np.exp(log_a)), "p": float(p_exp), "distance_steps": dist, "speeds": len(pts)}
    return out


def best_schedule(model: dict, speed: float) -> dict:
    """The per-class speeds of least modelled summed cost at the time of constant ``speed``."""
    names = list(model)
    d = np.array([model[c]["distance_steps"] for c in names])
    a = np.array([model[c]["a"] for c in names])
    p = np.array([model[c]["p"] for c in names])

    def cost(v):
        return float(np.sum(d / v * a * v**p))

    def time_(v):
        return float(np.sum(d / v))

    v0 = np.full(len(names), speed)
    t0, c0 = time_(v0), cost(v0)
    res = minimize(
        cost,
        v0,
        bounds=[(MIN_SPEED, 1.0)] * len(names),
        constraints=[{"type": "eq", "fun": lambda v: time_(v) - t0}],
        method="SLSQP",
    )
    return {
        "front_speed": speed,
        "speeds": {c: float(v) for c, v in zip(names, res.x, strict=True)},
        "modelled_cost_constant": c0,
        "modelled_cost_best": float(res.fun),
        "modelled_gain": 1.0 - float(res.fun) / c0,
    }


def drive(speeds: dict, eval_maps: tuple[int, ...], camera_maps: tuple[int, ...]) -> dict:
    """:class:`ClassSpeedSeeker` at ``speeds`` (class name -> fraction), evaluated like a reference."""
    ctrl = ClassSpeedSeeker(tuple(speeds.get(c, 1.0) for c in MAP_CLASSES))
    kw = env_kwargs()
    ev = evaluate_controller(ctrl, kw, eval_maps)["summary"]
    cam = evaluate_controller(ctrl, kw, camera_maps, camera=True, label_fn=rl_run._c3_label())["summary"]
    return {
        "speeds": speeds,
        "success_rate": ev["success_rate"],
        "time_to_goal_s": ev["time_to_goal_s"],
        "predicted_instability": ev["predicted_instability"],
        "episode_cost": ev["episode_cost"],
        "camera_time_to_goal_s": cam["time_to_goal_s"],
        "measured_c3": cam["measured_c3"],
        "camera_success_rate": cam["success_rate"],
    }


def camera_front(camera_maps: tuple[int, ...], speeds: tuple[float, ...] = FRONT_SPEEDS) -> list[dict]:
    """GoalSeeker at each constant speed on the camera maps: speed, camera time to goal and camera C3 (means over
    the maps) and ``per_map`` ``{map seed: (time to goal, C3)}``."""
    pts = []
    for sp in speeds:
        ev = evaluate_controller(
            GoalSeeker(speed=sp), env_kwargs(), camera_maps, camera=True, label_fn=rl_run._c3_label()
        )
        cam = ev["summary"]
        pts.append(
            {
                "speed_fraction": sp,
                "camera_time_to_goal_s": cam["time_to_goal_s"],
                "measured_c3": cam["measured_c3"],
                "per_map": {str(e["map_seed"]): (e["time_to_goal_s"], e["measured_c3"]) for e in ev["episodes"]},
            }
        )
    return pts


def per_map_below(points: list[dict], episodes: list[dict]) -> list[dict]:
    """Each camera episode of a controller against its own map's constant-speed front: map, time, C3, |yaw rate|,
    the front's C3 at that time and the fraction below it."""
    out = []
    for e in episodes:
        key = str(e["map_seed"])
        f = speed_front([p["per_map"][key][0] for p in points], [p["per_map"][key][1] for p in points])
        t, c3 = e["time_to_goal_s"], e["measured_c3"]
        out.append(
            {
                "map_seed": e["map_seed"],
                "time_to_goal_s": t,
                "measured_c3": c3,
                "mean_abs_yaw_rate_radps": e["mean_abs_yaw_rate_radps"],
                "front_c3": float(f.at(t)),
                "below_front": float(f.below(t, c3)),
            }
        )
    return out


def matches_reference(points: list[dict], path: Path) -> bool | None:
    """Whether the front's points repeat ``reference.json``'s (to 4 digits); None without the file."""
    if not path.is_file():
        return None
    refs = {r["speed_fraction"]: r for r in json.loads(path.read_text()).values() if "speed_fraction" in r}
    for p in points:
        r = refs.get(p["speed_fraction"])
        if r is None or any(abs(r[k][0] - p[k]) > 1e-3 for k in ("camera_time_to_goal_s", "measured_c3")):
            return False
    return True


def _pct(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{100 * x:.0f} %"


def report(res: dict, out: Path, command: str) -> None:
    lines = [
        "# How far below the constant-speed front a controller can get, by its speed alone or its path too — world: "
        f"{rl_run.world_text()}; "
        f"estimator: the shipped default (sha256 {res['estimator_sha256'][:12]}); command: `{command}`",
        "",
        f"Maps: the RL experiment's held-out maps {list(res['eval_maps'])} (camera C3 on {list(res['camera_maps'])}),"
        f" {rl_run.MAP_SIZE_M:g} m arenas, {rl_run.EPISODE_S:g} s episodes. The front: GoalSeeker at constant speed "
        "fractions on the camera maps, steering-compensated camera C3 / C3_max: "
        + ", ".join(
            f"{p['speed_fraction']:.2f}: ({p['camera_time_to_goal_s']:.2f} s, {p['measured_c3']:.3f})"
            for p in res["front"]
        )
        + {
            True: " (the points of `reference.json`)",
            False: " (not those of `reference.json`: other maps or estimator)",
            None: "",
        }[res["front_matches_reference"]]
        + ".",
        "",
        "## 1. Predicted instability per 0.1 s step, by the class under the robot (GoalSeeker)",
        "",
        "| speed fraction | " + " | ".join(f"{c} (steps)" for c in res["model"]) + " |",
        "|---:|" + "---:|" * len(res["model"]),
    ]
    for sp, per in res["response"].items():
        cells = [f"{per[c]['mean_cost']:.4f} ({per[c]['steps']})" if c in per else "-" for c in res["model"]]
        lines.append(f"| {float(sp):.2f} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## 2. Power law per class and the best speed schedule, modelled",
        "",
        "| class | a (cost at full speed) | exponent p | distance (steps at full speed) |",
        "|---|---:|---:|---:|",
    ]
    for c, m in res["model"].items():
        lines.append(f"| {c} | {m['a']:.4f} | {m['p']:.2f} | {m['distance_steps']:.0f} |")
    lines += [
        "",
        "| at the time of constant speed | best speed per class | modelled summed cost: constant | best | lower by |",
        "|---:|---|---:|---:|---:|",
    ]
    for b in res["best"]:
        sp = ", ".join(f"{c} {v:.2f}" for c, v in b["speeds"].items())
        lines.append(
            f"| {b['front_speed']:.2f} | {sp} | {b['modelled_cost_constant']:.1f} | {b['modelled_cost_best']:.1f} |"
            f" {_pct(b['modelled_gain'])} |"
        )
    lines += [
        "",
        "## 3. Driven: ClassSpeedSeeker (reads the true class ids ahead) against the front",
        "",
        "| schedule | success | time to goal (s) | predicted | camera time (s) | camera C3 | front at that time |"
        " below the front |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for d in res["driven"]:
        sp = ", ".join(f"{c} {v:.2f}" for c, v in d["speeds"].items())
        lines.append(
            f"| {d['name']}: {sp} | {d['success_rate']:.2f} | {d['time_to_goal_s']:.2f} |"
            f" {d['predicted_instability']:.3f} | {d['camera_time_to_goal_s']:.2f} | {d['measured_c3']:.3f} |"
            f" {d['front_c3']:.3f} | {_pct(d['below_front'])} |"
        )
    lines += _planned_lines(
        "4. Choosing the path too: the planner on the map's true classes, tracked in the env", res["planned"]
    )
    if res.get("sensed_planned"):
        n2f = res["near2far"]
        lines += _planned_lines(
            "5. Choosing the path from what the robot senses: replanning on the near-to-far map of the sensed ground",
            res["sensed_planned"],
            f"Model `{n2f['path']}` (sha256 {n2f['sha256'][:12]}; {n2f['samples']} pairs from {n2f['drives']} drives "
            f"on maps {n2f['map_seeds']}), unsensed ground at {n2f['prior']} per speed level "
            f"{n2f['levels']} m/s; a replan every {n2f['replan_period_s']:g} s (Dijkstra, 16-connected); the "
            "sensed observation's range sensor. The threshold is on the model's scale, not the table's of 4.",
        )
    lines += ["", f"Wall time {res['wall_s']:.0f} s.", ""]
    (out / "room.md").write_text("\n".join(lines))


def _planned_lines(title: str, rows: list[dict], note: str = "") -> list[str]:
    """A planner section: the summary per threshold, then each camera map against its own front."""
    lines = ["", f"## {title}", ""] + ([note, ""] if note else [])
    lines += [
        "| threshold | success | time to goal (s) | predicted | mean abs yaw rate (rad/s) | camera time (s) |"
        " camera C3 | front at that time | below the front |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for d in rows:
        lines.append(
            f"| {d['threshold']:g} | {d['success_rate']:.2f} | {d['time_to_goal_s']:.2f} |"
            f" {d['predicted_instability']:.3f} | {d['mean_abs_yaw_rate_radps']:.3f} |"
            f" {d['camera_time_to_goal_s']:.2f} | {d['measured_c3']:.3f} | {d['front_c3']:.3f} |"
            f" {_pct(d['below_front'])} |"
        )
    lines += [
        "",
        "Per camera map, against that map's own constant-speed front:",
        "",
        "| threshold | map | time to goal (s) | camera C3 | mean abs yaw rate (rad/s) | front at that time |"
        " below the front |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for d in rows:
        for e in d.get("per_map", []):
            lines.append(
                f"| {d['threshold']:g} | {e['map_seed']} | {e['time_to_goal_s']:.2f} | {e['measured_c3']:.3f} |"
                f" {e['mean_abs_yaw_rate_radps']:.3f} | {e['front_c3']:.3f} | {_pct(e['below_front'])} |"
            )
    return lines


#: What the study writes into ``--out``.
RESULT_FILES = ("room.md", "room.json")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=HERE, help="folder of room.md / .json (default: here)")
    ap.add_argument("--eval-maps", type=rl_run._seeds, default=rl_run.EVAL_MAPS, help="comma-separated map seeds")
    ap.add_argument("--camera-maps", type=rl_run._seeds, default=rl_run.CAMERA_MAPS, help="comma-separated seeds")
    ap.add_argument("--reference", type=Path, default=HERE / "reference.json", help="the front's references")
    ap.add_argument(
        "--near2far",
        type=Path,
        default=HERE / "near2far" / "near2far.pt",
        help="near-to-far checkpoint of section 5 (default: the one here)",
    )
    ap.add_argument("--no-sensed", action="store_true", help="leave section 5 (the sensed planner) out")
    ap.add_argument("--overwrite", action="store_true", help="replace room.md / room.json in --out")
    a = ap.parse_args(sys.argv[1:] if argv is None else argv)
    argv = sys.argv[1:] if argv is None else argv
    try:
        for s in (*a.eval_maps, *a.camera_maps):
            check_seed("a map seed", s)
        near2far = None if a.no_sensed else sensed_model(a.near2far)
        results = [a.out / n for n in RESULT_FILES]
        with staged_output(a.out, kind="dir", overwrite=a.overwrite, results=results) as out:
            text = study(a, out, argv, near2far)
    except StabilityNavError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return 2
    print(text)
    return 0


def near2far_facts(path: Path, model) -> dict:
    """What the page says of the sensed planner's model."""
    from stability_nav.provenance import file_sha256

    td = model.training_data
    try:
        shown = str(path.resolve().relative_to(REPO))
    except ValueError:
        shown = str(path)
    return {
        "path": shown,
        "sha256": file_sha256(path),
        "samples": td.get("samples"),
        "drives": td.get("drives"),
        "map_seeds": td.get("map_seeds"),
        "levels": list(model.spec.speed_levels_mps),
        "prior": " / ".join(f"{v:.3f}" for v in model.unknown_prior()),
        "replan_period_s": SensedPlanController.replan_period_s,
    }


def sensed_model(path: Path):
    """The near-to-far model of section 5, checked before any drive (its prior per speed level included)."""
    from stability_nav.estimator.near2far.model import load_near2far

    model = load_near2far(path)
    if model.unknown_prior() is None:
        raise ConfigError(
            f"--near2far {str(path)!r} records no mean training label per speed level (label_level_means), the "
            "prior of unsensed ground; use a checkpoint trained by this version (stability-nav near2far train), "
            "or --no-sensed."
        )
    return model


def study(a: argparse.Namespace, out: Path, argv: list[str], near2far=None) -> str:
    """Every part of the study; writes room.md and room.json into ``out`` and returns the page."""
    eval_maps, camera_maps = tuple(a.eval_maps), tuple(a.camera_maps)
    command = "python experiments/rl/room.py" + (" " + " ".join(argv) if argv else "")
    t0 = time.perf_counter()
    points = camera_front(camera_maps)
    front = speed_front([p["camera_time_to_goal_s"] for p in points], [p["measured_c3"] for p in points])
    response = class_response(eval_maps)
    model = fit(response)
    best = [best_schedule(model, sp) for sp in FRONT_SPEEDS[1:]]
    driven = []
    for b in best:
        if any(abs(b["front_speed"] - s) < 1e-6 for s in DRIVEN_AT):
            driven.append({"name": f"best at {b['front_speed']:.2f}", **drive(b["speeds"], eval_maps, camera_maps)})
    for smooth, rough in SELECTIVE:
        speeds = {"grass": smooth, "pavement": smooth, "dirt_rocks": rough, "dirt": rough}
        driven.append({"name": "selective", **drive(speeds, eval_maps, camera_maps)})
    from ompl import util as ou

    ou.RNG.setSeed(OMPL_SEED)
    plans = [planned(thr, eval_maps, camera_maps) for thr in PLAN_THRESHOLDS]
    sensed = [] if near2far is None else [planned(t, eval_maps, camera_maps, near2far) for t in SENSED_THRESHOLDS]
    for d in driven + plans + sensed:
        d["front_c3"] = float(front.at(d["camera_time_to_goal_s"]))
        if "episodes" in d:
            d["per_map"] = per_map_below(points, d["episodes"]["camera"])
        d["below_front"] = float(front.below(d["camera_time_to_goal_s"], d["measured_c3"]))
    res = {
        "estimator_sha256": rl_run.estimator_sha256(),
        "eval_maps": eval_maps,
        "camera_maps": camera_maps,
        "front": points,
        "front_matches_reference": matches_reference(points, a.reference),
        "response": response,
        "model": model,
        "best": best,
        "driven": driven,
        "planned": plans,
        "sensed_planned": sensed,
        "near2far": None if near2far is None else near2far_facts(a.near2far, near2far),
        "wall_s": time.perf_counter() - t0,
    }
    (out / "room.json").write_text(json.dumps(res, indent=2))
    report(res, out, command)
    return (out / "room.md").read_text()


if __name__ == "__main__":
    raise SystemExit(main())
