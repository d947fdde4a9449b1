"""PPO with cost_weight 0 against a positive weight on RoughTerrainNav-v0, several seeds, held-out evaluation.

Question: does minimising the *predicted* instability (the shipped estimator's score of the latest 8 x 200
window, the env's ``info["cost"]``) lower the *measured* instability (camera C3 of the frames, physics
stability metrics), and what does it cost in time to goal?

One command reruns everything (resumable: finished runs are skipped)::

    python experiments/rl/run.py                  # train + evaluate every (weight, seed), then the report
    python experiments/rl/run.py --overwrite      # also retrain the runs made with another shipped estimator
    python experiments/rl/run.py --report-only    # rebuild results.json / results.md / learning_curves.png

Design: both arms start from the same kind of policy, a behaviour-cloned copy of a scripted go-to-goal controller
(:class:`~stability_nav.rl.controllers.GoalSeeker`, ``TrainConfig.warm_start``), so the PPO budget goes into
learning how the cost changes the driving rather than into learning to reach a goal at all (from a random
initialisation 25 000 steps were not enough: ``results.md``, "Reading these numbers"). The scripted controller itself is
evaluated the same way at full and at a third of the top speed, as no-learning references (``reference.json``).

Per run ``runs/w<weight>_s<seed>/``: ``policy.zip``, ``config.json``, ``curves.csv`` (one row per training episode),
``logs/`` (SB3 CSV; TensorBoard too where installed) and ``eval.json``: the run folder is the one place a policy is
kept (``--ship RUN`` copies one into the package). Two worker processes at most (the machine has 2 cores). Every
``eval.json`` and reference records the sha256 of the shipped estimator it was made with (its score is the cost, the
predicted instability and the C3 scale); a run made with another estimator is stale: the command stops and names it,
and ``--overwrite`` retrains it (copy the folder elsewhere first to keep it).

``results.md``'s first line names the world, the estimator and the command; its hand-written section "Reading these
numbers" is kept when the page is rebuilt.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from stability_nav.provenance import pin_warning

HERE = Path(__file__).resolve().parent
#: Arms: key (the cost weight, as results.json is keyed) -> (cost weight, warm-up fraction, run-folder prefix).
#: Why 3 (results.md, "Reading these numbers"): with gamma 0.995 and the scripted controller's held-out episodes
#: under the estimator the weights were chosen on (full speed: 76 steps at predicted 0.118; a third of it: 206 steps
#: at 0.029; standing still: 0.0025), the discounted return of driving at a third of the top speed beats full speed
#: only above weight ~1.7, and at weight 3 standing still is still worse than driving slowly; weight 1 (run too,
#: ``--arms 0.0,1.0``) leaves full speed the better choice there. Weight 4.2 is weight 3 in raw C3: the score is C3 /
#: C3_max, and the shipped grid's C3_max (149.6) is 1.42x the 14-run grid's (105.6) that weight 3 was chosen on, so 3
#: x 1.42 keeps the penalty per unit of camera shake.
ARMS = {
    "0.0": (0.0, 0.0, "w0.0"),
    "1.0": (1.0, 0.0, "w1.0"),
    "3.0": (3.0, 0.0, "w3.0"),
    "4.2": (4.2, 0.0, "w4.2"),
}
WEIGHTS = tuple(ARMS)
#: The arms one plain command trains (about 45 min on 2 cores); results cover every arm with finished runs.
DEFAULT_ARMS = ("0.0", "3.0", "4.2")
SEEDS = (0, 1, 2)
TRAIN_MAPS = tuple(range(32))
EVAL_MAPS = tuple(range(1000, 1006))
CAMERA_MAPS = (1000, 1001, 1002)
MAP_SIZE_M = 15.0
EPISODE_S = 25.0
GAMMA = 0.995
LEARNING_RATE = 3e-4
DEMO_EPISODES = 64
#: Leaving the arena or rolling over must never be cheaper than driving on: 50 is more than the cost an episode
#: collects at weight 1 when it drives to the goal (about 80 steps x 0.2 at full speed).
ENV_KWARGS = {"out_of_arena_penalty": 50.0, "rollover_penalty": 50.0}
#: No-learning references: the scripted go-to-goal controller at these fractions of the top speed.
REFERENCES = {"goal_seeker_full_speed": 1.0, "goal_seeker_third_speed": 1.0 / 3.0}
PHYSICS_KEYS = ("mean_ssm_m", "min_ssm_m", "mean_fasm_rad", "mean_zmp_margin_m", "mean_abs_ltr")


def run_dir(arm: str, seed: int) -> Path:
    return HERE / "runs" / f"{ARMS[arm][2]}_s{seed}"


def estimator_sha256() -> str:
    """sha256 of the shipped estimator's weights (``stability_nav/estimator/weights/default.pt``)."""
    from stability_nav.estimator.runtime import default_weights_path

    return hashlib.sha256(default_weights_path().read_bytes()).hexdigest()


def made_with(result: Path, sha256: str) -> bool | None:
    """None if ``result`` (an eval.json / reference json) is missing, else whether the estimator ``sha256`` made it."""
    if not result.is_file():
        return None
    try:
        return json.loads(result.read_text()).get("estimator_sha256") == sha256
    except (OSError, ValueError):
        return False


def reusable_policy(out: Path, sha256: str) -> bool:
    """Whether ``out/policy.zip`` (a run whose evaluation did not finish) was trained with the estimator ``sha256``.

    Training writes ``estimator.sha256`` beside the policy; a policy without it, or with another, is trained again.
    """
    marker = out / "estimator.sha256"
    return (out / "policy.zip").is_file() and marker.is_file() and marker.read_text().strip() == sha256


def train_and_evaluate(weight: str, seed: int, timesteps: int, estimator: str) -> dict:
    """One (arm, seed): train, evaluate on held-out maps (camera C3 on CAMERA_MAPS), write eval.json."""
    import torch

    torch.set_num_threads(1)
    from stability_nav.estimator.labels.episodes import episode_c3
    from stability_nav.rl.evaluation import default_c3_max, evaluate_policy
    from stability_nav.rl.training import TrainConfig, train_policy

    out = run_dir(weight, seed)
    t0 = time.perf_counter()
    if not reusable_policy(out, estimator):
        cfg = TrainConfig(
            cost_weight=ARMS[weight][0],
            cost_warmup=ARMS[weight][1],
            timesteps=timesteps,
            seed=seed,
            map_seeds=TRAIN_MAPS,
            map_size_m=MAP_SIZE_M,
            max_episode_seconds=EPISODE_S,
            n_steps=512,
            batch_size=64,
            n_epochs=10,
            learning_rate=LEARNING_RATE,
            gamma=GAMMA,
            warm_start=True,
            demo_episodes=DEMO_EPISODES,
            env_kwargs=dict(ENV_KWARGS),
        )
        train_policy(cfg, out)
        (out / "estimator.sha256").write_text(estimator + "\n")
    train_s = time.perf_counter() - t0
    peak_train_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    plain = evaluate_policy(out, EVAL_MAPS)
    c3_max = default_c3_max()
    cam = evaluate_policy(out, CAMERA_MAPS, camera=True, label_fn=lambda rec: episode_c3(rec, c3_max))
    res = {
        "weight": weight,
        "seed": seed,
        "timesteps": timesteps,
        "estimator_sha256": estimator,
        "train_wall_s": round(train_s, 1),
        "eval_wall_s": round(time.perf_counter() - t0 - train_s, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "peak_rss_after_training_mb": round(peak_train_mb, 1),
        "eval": plain,
        "camera_eval": cam,
    }
    (out / "eval.json").write_text(json.dumps(res, indent=2))
    return res


def evaluate_reference(name: str, estimator: str) -> dict:
    """The scripted controller at REFERENCES[name] x top speed, evaluated like a trained policy."""
    from stability_nav.estimator.labels.episodes import episode_c3
    from stability_nav.rl.controllers import GoalSeeker
    from stability_nav.rl.evaluation import default_c3_max, evaluate_controller

    t0 = time.perf_counter()
    kw = {**ENV_KWARGS, "map_size_m": MAP_SIZE_M, "max_episode_seconds": EPISODE_S, "cost_weight": 0.0}
    ctrl = GoalSeeker(speed=REFERENCES[name])
    c3_max = default_c3_max()
    res = {
        "name": name,
        "speed_fraction": REFERENCES[name],
        "estimator_sha256": estimator,
        "eval": evaluate_controller(ctrl, kw, EVAL_MAPS),
        "camera_eval": evaluate_controller(
            ctrl, kw, CAMERA_MAPS, camera=True, label_fn=lambda rec: episode_c3(rec, c3_max)
        ),
    }
    res["eval_wall_s"] = round(time.perf_counter() - t0, 1)
    out = HERE / "references"
    out.mkdir(exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(res, indent=2))
    return res


def _per_seed(evals: list[dict], key: str, camera: bool = False) -> list[float | None]:
    """One value per seed; None (JSON null) where there is none (e.g. time to goal without a success)."""
    part = "camera_eval" if camera else "eval"
    values = [float(e[part]["summary"].get(key, float("nan"))) for e in evals]
    return [round(v, 4) if np.isfinite(v) else None for v in values]


def aggregate(timesteps: int) -> dict:
    """results.json: per cost weight, per-seed lists of every reported quantity (seed order in ``seeds``)."""
    out = {}
    for w in WEIGHTS:
        evals = [json.loads(p.read_text()) for s in SEEDS if (p := run_dir(w, s) / "eval.json").is_file()]
        if not evals:
            continue
        entry = {
            "seeds": [e["seed"] for e in evals],
            "timesteps": timesteps,
            "success_rate": _per_seed(evals, "success_rate"),
            "time_to_goal_s": _per_seed(evals, "time_to_goal_s"),
            "predicted_instability": _per_seed(evals, "predicted_instability"),
            "measured_c3": _per_seed(evals, "measured_c3", camera=True),
            "camera_predicted_instability": _per_seed(evals, "predicted_instability", camera=True),
            **{k: _per_seed(evals, k) for k in PHYSICS_KEYS},
            "physics_error_rate": _per_seed(evals, "physics_error"),
            **{k: _per_seed(evals, k) for k in ("end_goal", "end_rollover", "end_out_of_arena", "end_time_limit")},
            "train_wall_s": [e["train_wall_s"] for e in evals],
            "peak_rss_mb": [e["peak_rss_mb"] for e in evals],
            "eval_maps": list(EVAL_MAPS),
            "camera_maps": list(CAMERA_MAPS),
            "cost_weight": ARMS[w][0],
            "cost_warmup": ARMS[w][1],
        }
        out[w] = entry
    (HERE / "results.json").write_text(json.dumps(out, indent=2))
    refs = {}
    for name in REFERENCES:
        f = HERE / "references" / f"{name}.json"
        if f.is_file():
            r = json.loads(f.read_text())
            refs[name] = {k: _per_seed([r], k) for k in _REF_KEYS}
            refs[name].update(
                {
                    "measured_c3": _per_seed([r], "measured_c3", camera=True),
                    "camera_predicted_instability": _per_seed([r], "predicted_instability", camera=True),
                    "speed_fraction": r["speed_fraction"],
                }
            )
    (HERE / "reference.json").write_text(json.dumps(refs, indent=2))
    return out


#: The summary keys of a reference (one value each, as one-element lists like a single seed).
_REF_KEYS = (
    "success_rate",
    "time_to_goal_s",
    "predicted_instability",
    *PHYSICS_KEYS,
    "physics_error",
    "end_goal",
    "end_rollover",
    "end_out_of_arena",
    "end_time_limit",
)


def _fmt(values: list[float | None]) -> str:
    v = np.array([np.nan if x is None else x for x in values], float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return "n/a"
    return f"{v.mean():.3f} ± {v.std():.3f} (n={v.size})"


def _fmt_single(values: list[float | None]) -> str:
    """A reference's one value (a deterministic controller: no spread over seeds)."""
    v = values[0] if values else None
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.3f}"


def learning_curves(path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    colours = {"0.0": "tab:blue", "1.0": "tab:orange", "3.0": "tab:red", "4.2": "tab:purple"}
    for w in WEIGHTS:
        for s in SEEDS:
            f = run_dir(w, s) / "curves.csv"
            if not f.is_file() or not (run_dir(w, s) / "eval.json").is_file() or f.stat().st_size == 0:
                continue  # only finished runs with a curve (a running job's file may be empty or end mid-row)
            data = np.atleast_1d(np.genfromtxt(f, delimiter=",", names=True))
            if data.size < 2 or data.dtype.names is None:
                continue
            k = max(1, min(20, data.size // 5))
            smooth = lambda x, k=k: np.convolve(x, np.ones(k) / k, mode="valid")  # noqa: E731
            t = data["timesteps"][k - 1 :]
            label = _arm_label(w) if s == SEEDS[0] else None
            for ax, col in zip(axes, ("episode_return", "mean_cost", "success"), strict=True):
                ax.plot(t, smooth(data[col]), color=colours[w], alpha=0.7, label=label)
    for ax, title in zip(axes, ("episode return", "mean predicted instability", "success rate"), strict=True):
        ax.set(xlabel="timesteps", title=f"{title} (moving mean)")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _arm_label(arm: str) -> str:
    weight, warmup, _ = ARMS[arm]
    return f"cost_weight {weight:g}" + (f" (warm-up {warmup:g})" if warmup else "")


def _camera_episode_pairs() -> list[tuple[float, float]]:
    """(predicted instability, measured C3) of every finished camera episode, runs and references."""
    files = [run_dir(w, s) / "eval.json" for w in WEIGHTS for s in SEEDS]
    files += [HERE / "references" / f"{n}.json" for n in REFERENCES]
    pairs = []
    for f in files:
        if f.is_file():
            for e in json.loads(f.read_text())["camera_eval"]["episodes"]:
                p, c = e.get("predicted_instability", np.nan), e.get("measured_c3", np.nan)
                if np.isfinite(p) and np.isfinite(c):
                    pairs.append((p, c))
    return pairs


def _correlation(pairs: list[tuple[float, float]], what: str) -> list[str]:
    """Report lines: Spearman and Pearson of (predicted instability, measured C3) pairs; none below 3 pairs."""
    if len(pairs) < 3:
        return []
    from scipy.stats import pearsonr, spearmanr

    p, c = np.array(pairs).T
    return [
        "",
        f"{what}, mean predicted instability against measured C3 / C3_max: Spearman {spearmanr(p, c)[0]:.2f}, "
        f"Pearson {pearsonr(p, c)[0]:.2f}.",
    ]


def _ref_label(name: str) -> str:
    return f"GoalSeeker at {REFERENCES[name]:.2g} x top speed (no learning)"


def world_text() -> str:
    """The world the env realises its maps in: the package's default camera exposure and pavement."""
    from stability_nav.robot import LABEL_CAMERA_EXPOSURE_S
    from stability_nav.terrain import TERRAIN_CLASSES

    pits = TERRAIN_CLASSES["pavement"].potholes.density_per_m2 > 0
    exposure = f"{LABEL_CAMERA_EXPOSURE_S * 1e3:.1f} ms exposure" if LABEL_CAMERA_EXPOSURE_S else "sharp frames"
    return f"default ({exposure}, {'potholed' if pits else 'plain'} pavement)"


#: The hand-written section of ``results.md`` that a rebuilt page keeps (everything from this heading on).
READING_HEADING = "## Reading these numbers"


def kept_reading(page: Path) -> str | None:
    """The section of ``page`` from :data:`READING_HEADING` to its end, or None when it has none."""
    text = page.read_text() if page.is_file() else ""
    at = text.find(READING_HEADING)
    return text[at:] if at >= 0 else None


def report(results: dict, timesteps: int, command: str | None = None) -> None:
    rows = [
        ("success rate (held-out maps)", "success_rate"),
        ("time to goal (s, successful episodes)", "time_to_goal_s"),
        ("mean predicted instability", "predicted_instability"),
        ("measured C3 / C3_max (camera maps)", "measured_c3"),
        ("predicted instability, same camera episode", "camera_predicted_instability"),
        ("mean static stability margin (m)", "mean_ssm_m"),
        ("min static stability margin (m)", "min_ssm_m"),
        ("mean force-angle margin (rad)", "mean_fasm_rad"),
        ("mean ZMP margin (m)", "mean_zmp_margin_m"),
        ("mean abs(LTR)", "mean_abs_ltr"),
        ("physics errors per episode", "physics_error_rate"),
        ("episodes ending: rollover", "end_rollover"),
        ("episodes ending: left the arena", "end_out_of_arena"),
        ("episodes ending: time limit", "end_time_limit"),
        ("training wall time (s)", "train_wall_s"),
        ("peak RSS of the run's process (MB)", "peak_rss_mb"),
    ]
    ws = [w for w in WEIGHTS if w in results]
    if not ws:
        return
    ref_file = HERE / "reference.json"
    refs = json.loads(ref_file.read_text()) if ref_file.is_file() else {}
    ref_names = [n for n in REFERENCES if n in refs]
    for n in ref_names:
        refs[n].setdefault("physics_error_rate", refs[n].get("physics_error"))
    lines = [
        f"# PPO on RoughTerrainNav-v0: {' vs '.join(_arm_label(w) for w in ws)} — world: {world_text()}; estimator: "
        f"the shipped default (`estimator/weights/default.pt`, sha256 {estimator_sha256()[:12]}); command: "
        f"`{command or 'python experiments/rl/run.py'}`",
        "",
        "SB3 PPO (MlpPolicy 64x64, n_steps 512, batch 64, 10 epochs, lr "
        f"{LEARNING_RATE:g}, gamma {GAMMA:g}, VecNormalize on observations), warm-started by behaviour cloning of "
        f"the scripted GoalSeeker ({DEMO_EPISODES} noisy demonstration episodes per run on the training maps; actor, "
        f"critic at the arm's weight and observation statistics), then **{timesteps} PPO env steps per run** "
        f"({timesteps / 10:.0f} s of simulated driving), seeds {list(SEEDS)}; training maps: generated "
        f"{MAP_SIZE_M:g} m x {MAP_SIZE_M:g} m arenas with seeds {TRAIN_MAPS[0]}..{TRAIN_MAPS[-1]} (one per "
        f"episode), {EPISODE_S:g} s episodes. Evaluation: deterministic policy, one episode on each held-out map "
        f"{list(EVAL_MAPS)}; leaving the arena and rolling over cost {ENV_KWARGS['out_of_arena_penalty']:g}; "
        "camera C3 from the 60 Hz label camera (640x480, 2 m ArUco board 3 m behind the goal) "
        f"on maps {list(CAMERA_MAPS)}, window C3 of the paper divided by the shipped estimator's C3_max. Every arm "
        "computes the cost with the shipped estimator; weight 0 only leaves it out of the reward. The GoalSeeker "
        "columns are the scripted controller itself (no learning), evaluated on the same maps. "
        "Values: mean ± std over seeds (n = seeds with a finite value).",
        "",
        "| quantity | " + " | ".join([_arm_label(w) for w in ws] + [_ref_label(n) for n in ref_names]) + " |",
        "|---|" + "---|" * (len(ws) + len(ref_names)),
    ]
    for label, key in rows:
        cells = [_fmt(results[w][key]) for w in ws]
        cells += [_fmt_single(refs[n][key]) if key in refs[n] else "" for n in ref_names]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    pairs = [
        (p, c)
        for w in ws
        for p, c in zip(results[w]["camera_predicted_instability"], results[w]["measured_c3"], strict=True)
        if p is not None and c is not None
    ]
    lines += _correlation(pairs, f"Across the {len(pairs)} policies' camera episodes (every arm and seed), per policy")
    ep_pairs = _camera_episode_pairs()
    lines += _correlation(
        ep_pairs,
        f"Per camera episode ({len(ep_pairs)} episodes: every policy and reference on maps {list(CAMERA_MAPS)})",
    )
    lines += ["", "![learning curves](learning_curves.png)", ""]
    if (reading := kept_reading(HERE / "results.md")) is not None:
        lines += [reading]
    (HERE / "results.md").write_text("\n".join(lines))
    print("\n".join(lines))


def ship(run_name: str) -> Path:
    """Copy ``runs/<run_name>/policy.zip`` to the package's demo policy, with its config, source and sha256."""
    import hashlib

    src = HERE / "runs" / run_name
    cfg = json.loads((src / "config.json").read_text())
    dest = HERE.parents[1] / "rl" / "policies"
    data = (src / "policy.zip").read_bytes()
    meta = {
        "description": (
            f"SB3 PPO (MlpPolicy 64x64) on stability_nav/RoughTerrainNav-v0 with cost weight {cfg['cost_weight']:g} "
            f"(reward minus {cfg['cost_weight']:g} x the shipped estimator's predicted instability), warm-started "
            f"from the behaviour-cloned GoalSeeker, {cfg['timesteps']} PPO steps; copied from "
            f"experiments/rl/runs/{run_name}/policy.zip (python experiments/rl/run.py --ship {run_name})."
        ),
        "source": f"experiments/rl/runs/{run_name}/policy.zip",
        "sha256": hashlib.sha256(data).hexdigest(),
        **cfg,
    }
    (dest / "ppo_rough_terrain_nav.zip").write_bytes(data)
    (dest / "ppo_rough_terrain_nav.json").write_text(json.dumps(meta, indent=2))
    return dest / "ppo_rough_terrain_nav.zip"


def pending(arms: list[str], overwrite: bool) -> tuple[list[tuple[str, int]], list[str], str]:
    """(arm, seed) runs and references still to make with the shipped estimator, and its sha256.

    Results made with another estimator are stale: a one-line error names them, or with ``overwrite`` they are
    removed here and made again.
    """
    sha = estimator_sha256()
    state = {run_dir(w, s): made_with(run_dir(w, s) / "eval.json", sha) for s in SEEDS for w in arms}
    state.update({(p := HERE / "references" / f"{n}.json"): made_with(p, sha) for n in REFERENCES})
    stale = [p for p, ok in state.items() if ok is False]
    if stale and not overwrite:
        names = ", ".join(p.relative_to(HERE).as_posix() for p in stale)
        sys.exit(
            f"ERROR: {names} made with another estimator than the shipped one (sha256 {sha[:12]}); pass "
            "--overwrite to retrain them (archive them first to keep them), or --report-only."
        )
    for p in stale:
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    jobs = [(w, s) for s in SEEDS for w in arms if not state[run_dir(w, s)]]
    refs = [n for n in REFERENCES if not state[HERE / "references" / f"{n}.json"]]
    return jobs, refs, sha


def command_line(a: argparse.Namespace) -> str:
    """The command of the results page: ``python experiments/rl/run.py`` and the options off their defaults."""
    shown = f" --timesteps {a.timesteps}" if a.timesteps != 20_000 else ""
    shown += f" --arms {a.arms}" if a.arms != ",".join(DEFAULT_ARMS) else ""
    shown += f" --workers {a.workers}" if a.workers != 2 else ""
    return "python experiments/rl/run.py" + shown


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=20_000, help="PPO env steps per run (budget: ~1 h on 2 cores).")
    ap.add_argument("--workers", type=int, default=2, choices=(1, 2))
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--arms", default=",".join(DEFAULT_ARMS), help=f"Cost-weight arms to train, of {list(ARMS)}.")
    ap.add_argument(
        "--overwrite", action="store_true", help="retrain the runs made with another estimator (stale ones)"
    )
    ap.add_argument("--ship", metavar="RUN", help="Ship runs/RUN/policy.zip as the package's demo policy and exit.")
    a = ap.parse_args()
    if not a.report_only and (warning := pin_warning(HERE.parents[1] / "constraints.txt")):
        print(warning, file=sys.stderr)
    if a.ship:
        print(f"shipped: {ship(a.ship)}")
        return
    if not a.report_only:
        arms = [w.strip() for w in a.arms.split(",") if w.strip()]
        unknown = [w for w in arms if w not in ARMS]
        if unknown:
            ap.error(f"--arms: unknown arm(s) {unknown}; choose from {list(ARMS)}")
        jobs, refs, sha = pending(arms, a.overwrite)
        with ProcessPoolExecutor(max_workers=a.workers) as pool:
            futures = {pool.submit(evaluate_reference, n, sha): (n, None) for n in refs}  # short: first
            futures.update({pool.submit(train_and_evaluate, w, s, a.timesteps, sha): (w, s) for w, s in jobs})
            for fut in as_completed(futures):
                w, s = futures[fut]
                try:
                    r = fut.result()
                    print(f"done w={w} s={s}: {r['eval']['summary']}", flush=True)
                except Exception as err:  # one failed run must not lose the others
                    print(f"FAILED w={w} s={s}: {err!r}", file=sys.stderr, flush=True)
                try:  # a partial report must never stop the remaining runs
                    results = aggregate(a.timesteps)
                    if results:
                        learning_curves(HERE / "learning_curves.png")
                        report(results, a.timesteps, command_line(a))
                except Exception as err:
                    print(f"partial report failed: {err!r}", file=sys.stderr, flush=True)
    results = aggregate(a.timesteps)
    learning_curves(HERE / "learning_curves.png")
    report(results, a.timesteps, command_line(a))


if __name__ == "__main__":
    main()
