"""Running a controller on RoughTerrainNav-v0: a trained run's policy, one rollout, why an episode ended, and the
evaluation over held-out maps.

>>> ev = evaluate_policy("runs/w1_s0", map_seeds=(1000, 1001), label_fn=None)

Camera C3 of an episode needs the labeller, which this package does not import: the caller passes
``label_fn(EpisodeRecording) -> float`` (e.g. :func:`stability_nav.estimator.labels.episodes.episode_c3`).
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stability_nav.envs.nav_env import METRIC_KEYS, EpisodeRecording, RoughTerrainNavEnv, observation_parts
from stability_nav.errors import ConfigError, MissingFileError, ModelError
from stability_nav.limits import check_seed
from stability_nav.rl.residual import BASE_ACTION_PART, MIN_FRACTION, ResidualSpeedPolicy
from stability_nav.rl.training import ALGOS, CONFIG_FILE, POLICY_FILE


class NavPolicy:
    """A trained PPO or SAC policy with the observation normalisation it was trained with.

    ``predict(obs, deterministic=True) -> (action, None)`` as SB3's, on the env's raw observations: with
    ``config["obs_norm"]`` (``TrainConfig.normalize``) each observation becomes
    ``clip((obs - mean) / sqrt(var + epsilon), -clip, clip)`` first.

    Args:
        model: The SB3 model.
        config: The run's ``config.json`` (or the shipped policy's JSON).
    """

    def __init__(self, model, config: dict) -> None:
        self.model, self.config = model, config
        norm = config.get("obs_norm")
        self._norm = None
        if norm is not None:
            mean, var = np.asarray(norm["mean"], np.float64), np.asarray(norm["var"], np.float64)
            self._norm = (mean, np.sqrt(var + float(norm["epsilon"])), float(norm["clip"]))

    @classmethod
    def load(cls, policy_zip: str | Path, config: dict) -> NavPolicy:
        """The policy of ``policy_zip`` loaded by the SB3 class of ``config["algo"]`` (none: PPO)."""
        return cls(sb3_class(config.get("algo", "ppo")).load(policy_zip, device="cpu"), config)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        if self._norm is None:
            return obs
        mean, std, clip = self._norm
        return np.clip((obs - mean) / std, -clip, clip).astype(np.float32)

    def predict(self, obs: np.ndarray, deterministic: bool = True):
        return self.model.predict(self.normalize(obs), deterministic=deterministic)


def sb3_class(algo: str):
    """SB3's class of a run's ``algo`` (:data:`~stability_nav.rl.training.ALGOS`): PPO (also for PPO-Lagrangian
    zips) or SAC."""
    from stable_baselines3 import PPO, SAC

    classes = {"ppo": PPO, "sac": SAC}
    if algo not in classes:
        raise ConfigError(f"algo must be one of {ALGOS}, got {algo!r}; train the run again.")
    return classes[algo]


#: Keys every run configuration needs, with their JSON types (``config.json`` of a run, the shipped policy's JSON).
RUN_CONFIG_KEYS: dict[str, tuple[type, ...]] = {
    "map_size_m": (int, float),
    "cost_weight": (int, float),
    "max_episode_seconds": (int, float),
}
_OPTIONAL_KEYS: dict[str, tuple[type, ...]] = {
    "env_kwargs": (dict,),
    "obs_norm": (dict, type(None)),
    "algo": (str,),
}
_OBS_NORM_KEYS = ("mean", "var", "epsilon", "clip")


def _read_config(path: Path) -> dict:
    """A run configuration, its keys and types checked; ConfigError names the file and the key."""
    try:
        cfg = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"Run configuration {str(path)!r} is not JSON ({err}); train the run again.") from err
    if not isinstance(cfg, dict):
        raise ConfigError(f"Run configuration {str(path)!r} is not a JSON object; train the run again.")
    missing = [k for k in RUN_CONFIG_KEYS if k not in cfg]
    if missing:
        raise ConfigError(f"Run configuration {str(path)!r} lacks {missing}; train the run again.")
    for key, types in {**RUN_CONFIG_KEYS, **_OPTIONAL_KEYS}.items():
        value = cfg.get(key)
        if key in cfg and (isinstance(value, bool) or not isinstance(value, types)):
            want = " or ".join("null" if t is type(None) else t.__name__ for t in types)
            raise ConfigError(f"Run configuration {str(path)!r}: {key} = {value!r} is not {want}; train the run again.")
    norm = cfg.get("obs_norm")
    if norm is not None and any(k not in norm for k in _OBS_NORM_KEYS):
        raise ConfigError(f"Run configuration {str(path)!r}: obs_norm lacks one of {list(_OBS_NORM_KEYS)}.")
    if cfg.get("algo", "ppo") not in ALGOS:
        raise ConfigError(f"Run configuration {str(path)!r}: algo = {cfg['algo']!r} is not one of {list(ALGOS)}.")
    return cfg


def _load_policy(path: Path, algo: str = "ppo"):
    """The SB3 model of ``path``, loaded by the class of ``algo`` (the run configuration's)."""
    cls = sb3_class(algo)
    if not zipfile.is_zipfile(path):
        raise ModelError(f"Policy {str(path)!r} is not an SB3 policy zip (truncated or another file); train again.")
    try:
        return cls.load(path, device="cpu")
    except Exception as err:  # SB3 raises whatever its zip, pickle or torch reader raised
        raise ModelError(
            f"Policy {str(path)!r} is not a readable SB3 {algo.upper()} policy ({type(err).__name__}: {err}); the "
            "run configuration's algo names the learner that wrote it; train again."
        ) from err


def run_observation_parts(cfg: dict, config_path: str | Path = "the run configuration") -> tuple:
    """``(name, low, high, size)`` of the observation the env of a run's configuration gives
    (:func:`~stability_nav.envs.nav_env.observation_parts`; the class ids' upper bound, which depends on the map, NaN),
    then, for a residual speed policy (``base``), the base's command.

    Raises:
        ConfigError: ``env_kwargs`` name an unknown ``terrain_obs``, or ``near2far`` without the sensed observation.
    """
    kw = cfg.get("env_kwargs", {})
    try:
        parts = observation_parts(
            kw.get("patch_cells", 8),
            bool(kw.get("include_imu_window", False)),
            kw.get("terrain_obs", "oracle"),
            kw.get("near2far") is not None,
        )
    except ConfigError as err:
        raise ConfigError(f"Run configuration {str(config_path)!r}: env_kwargs: {err}") from err
    return parts if cfg.get("base") is None else (*parts, BASE_ACTION_PART)


def _layout_mismatch(space, parts: tuple) -> str | None:
    """Where a policy's observation bounds differ from the env's parts (NaN bounds are not compared), or None."""
    low, high = np.asarray(space.low, np.float64).ravel(), np.asarray(space.high, np.float64).ravel()
    at = 0
    for name, lo, hi, n in parts:
        got_lo, got_hi = low[at : at + n], high[at : at + n]
        ok_lo = np.isnan(lo) or np.allclose(got_lo, lo, rtol=1e-6, atol=1e-6)
        ok_hi = np.isnan(hi) or np.allclose(got_hi, hi, rtol=1e-6, atol=1e-6)
        if not (ok_lo and ok_hi):
            env = f"[{_bound(lo)}, {_bound(hi)}]"
            policy = f"[{got_lo.min():g}, {got_hi.max():g}]"
            return f"values {at}..{at + n - 1} ({name}) lie in {env} for the env, in {policy} for the policy"
        at += n
    return None


def _bound(value: float) -> str:
    return "K-1" if np.isnan(value) else f"{value:g}"


def _check_layout(model, cfg: dict, config_path: Path, policy_path: Path) -> None:
    """The policy's observation layout (length and bounds), the normalisation's and the env's (from the run's
    env_kwargs: patch_cells, include_imu_window, terrain_obs, near2far) agree."""
    parts = run_observation_parts(cfg, config_path)
    n_env = sum(n for *_, n in parts)
    n_policy = int(np.prod(model.observation_space.shape))
    terrain = cfg.get("env_kwargs", {}).get("terrain_obs", "oracle")
    if n_policy != n_env:
        raise ModelError(
            f"Policy {str(policy_path)!r} takes observations of {n_policy} values but the env of "
            f"{str(config_path)!r} gives {n_env} (another observation layout: patch_cells, include_imu_window, "
            "terrain_obs, near2far); evaluate it with the configuration it was trained with."
        )
    if (where := _layout_mismatch(model.observation_space, parts)) is not None:
        raise ModelError(
            f"Policy {str(policy_path)!r} was trained on another observation layout than the env of "
            f"{str(config_path)!r} (terrain_obs {terrain!r}) gives: {where}; evaluate it with the configuration it "
            "was trained with (env_kwargs.terrain_obs, near2far)."
        )
    norm = cfg.get("obs_norm")
    for key in ("mean", "var") if norm is not None else ():
        n = len(norm[key]) if isinstance(norm[key], list) else -1
        if n != n_env:
            raise ConfigError(
                f"Run configuration {str(config_path)!r}: obs_norm.{key} has {n} values, the observation {n_env}; "
                "train the run again."
            )


def load_run(
    run_dir: str | Path, *, policy_file: str = POLICY_FILE, config_file: str = CONFIG_FILE
) -> tuple[NavPolicy, dict]:
    """``(NavPolicy, config dict)`` of a training run folder (or the shipped policy), checked before use.

    Checks, in order: both files exist; the configuration is a JSON object with :data:`RUN_CONFIG_KEYS` (and
    ``env_kwargs`` / ``obs_norm`` / ``algo`` of the right types); the policy is a readable SB3 zip of the run's
    ``algo`` (PPO, also PPO-Lagrangian's, when none is recorded; SAC); its observation
    layout is the one the configured env gives (its length, and that of ``obs_norm``; the bounds of each part,
    which tell the true class ids of ``terrain_obs="oracle"`` from the known mask of ``"sensed"``).

    Args:
        run_dir: The folder.
        policy_file, config_file: File names inside it (a run's ``policy.zip`` / ``config.json`` by default).

    Raises:
        MissingFileError: A file is missing.
        ConfigError: The configuration is not JSON, lacks a key, holds a wrong type or an unknown terrain_obs.
        ModelError: The policy file is not a readable SB3 zip, or takes another observation layout.
    """
    run = Path(run_dir)
    policy_path, config_path = run / policy_file, run / config_file
    for path in (policy_path, config_path):
        if not path.is_file():
            raise MissingFileError(f"{str(path)!r} not found; train a policy first (stability-nav rl train).")
    cfg = _read_config(config_path)
    model = _load_policy(policy_path, cfg.get("algo", "ppo"))
    _check_layout(model, cfg, config_path, policy_path)
    return NavPolicy(model, cfg), cfg


#: The words of each :func:`episode_end` reason in reports (the demo's ``rl/rollout.json``).
END_WORDS: dict[str, str] = {
    "goal": "reached the goal",
    "rollover": "rolled over",
    "out_of_arena": "left the arena",
    "physics_error": "physics error",
    "time_limit": "time limit",
    "terminated": "terminated",
}


@dataclass(frozen=True, eq=False)
class Rollout:
    """One deterministic episode of a policy on RoughTerrainNav-v0.

    Attributes:
        info: The ``info`` of the last step.
        terminated: Whether the last step terminated (goal, rollover, out of the arena) rather than truncated.
        costs: Predicted instability of each step whose cost was valid (``info["cost_valid"]``), in step order.
        steps: Number of steps taken.
    """

    info: dict
    terminated: bool
    costs: list[float]
    steps: int

    @property
    def end(self) -> str:
        """Why the episode ended (:func:`episode_end`)."""
        return episode_end(self.info, self.terminated)


def rollout(env: RoughTerrainNavEnv, policy, seed: int, on_step: Callable[[dict], None] | None = None) -> Rollout:
    """Reset ``env`` with ``seed`` and step the deterministic ``policy`` until the episode terminates or truncates.

    Args:
        env: The env.
        policy: Any controller with SB3's ``predict(obs, deterministic) -> (action, state)``, on raw observations.
        seed: Reset seed.
        on_step: Called with each step's ``info`` after the step (e.g. to record the path or advance a progress bar).
    """
    obs, info = env.reset(seed=seed)
    costs: list[float] = []
    term = trunc = False
    steps = 0
    while not (term or trunc):
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, term, trunc, info = env.step(action)
        steps += 1
        if info["cost_valid"]:
            costs.append(info["cost"])
        if on_step is not None:
            on_step(info)
    return Rollout(info=info, terminated=bool(term), costs=costs, steps=steps)


def run_episode(
    env: RoughTerrainNavEnv, policy, seed: int, label_fn: Callable[[EpisodeRecording], float] | None = None
) -> dict[str, float]:
    """One deterministic episode (:func:`rollout`); per-episode means of the cost, of the physics metrics and of
    the body's |yaw rate| (``mean_abs_yaw_rate_radps``), and ``episode_cost``, the sum of the valid costs (what a
    PPO-Lagrangian cost limit bounds).

    ``label_fn(EpisodeRecording)`` gives the camera C3: a number (``measured_c3``) or a dict of named values
    (e.g. ``{"measured_c3": compensated, "measured_c3_paper": paper}``), added as they are.
    """
    metrics: dict[str, list[float]] = {k: [] for k in METRIC_KEYS}

    yaw: list[float] = []

    def record(info: dict) -> None:
        for k in METRIC_KEYS:
            metrics[k].append(abs(info[k]) if k == "ltr" else info[k])
        yaw.append(abs(info["yaw_rate_radps"]))

    ro = rollout(env, policy, seed, on_step=record)
    info, costs = ro.info, ro.costs
    success = bool(info["is_success"])
    out = {
        "end": ro.end,
        "success": float(success),
        "time_to_goal_s": info["time_s"] if success else float("nan"),
        "episode_s": info["time_s"],
        "predicted_instability": float(np.mean(costs)) if costs else float("nan"),
        "episode_cost": float(np.sum(costs)),
        "physics_error": float(bool(info["physics_error"])),
        **{f"mean_{'abs_ltr' if k == 'ltr' else k}": float(np.mean(v)) for k, v in metrics.items() if v},
        "min_ssm_m": float(np.min(metrics["ssm_m"])) if metrics["ssm_m"] else float("nan"),
    }
    out["mean_abs_yaw_rate_radps"] = float(np.mean(yaw)) if yaw else float("nan")
    if label_fn is not None:
        measured = label_fn(env.episode_recording())
        if isinstance(measured, dict):
            out.update({k: float(v) for k, v in measured.items()})
        else:
            out["measured_c3"] = float(measured)
    return out


def episode_end(info: dict, terminated: bool) -> str:
    """Why an episode ended, from its last ``info``: one of the keys of :data:`END_WORDS`.

    ``goal``, ``rollover`` (a rollover penalty was paid), ``out_of_arena`` (an out-of-arena penalty was paid),
    ``physics_error`` (the simulation failed; the step truncates with zero reward terms), else ``time_limit`` when
    the step truncated or ``terminated``.
    """
    if info["is_success"]:
        return "goal"
    if info["reward_rollover"] != 0:
        return "rollover"
    if info["reward_out_of_arena"] != 0:
        return "out_of_arena"
    if info["physics_error"]:
        return "physics_error"
    return "terminated" if terminated else "time_limit"


def describe_end(info: dict, terminated: bool) -> str:
    """:func:`episode_end` in words (:data:`END_WORDS`); a physics error quotes its message."""
    end = episode_end(info, terminated)
    if end == "physics_error":
        return f"{END_WORDS[end]} ({info['physics_error']})"
    return END_WORDS[end]


def default_c3_max() -> float | None:
    """C3_max of the shipped estimator's training data (what a predicted 1.0 stands for)."""
    from stability_nav.estimator.runtime import load_default

    return load_default().c3_max


def _finite_mean(values: Sequence[float]) -> float:
    """Mean of the finite values; NaN (without numpy's empty-slice warning) when there are none."""
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def evaluate_policy(
    run_dir: str | Path,
    map_seeds: Sequence[int] = (1000, 1001, 1002, 1003),
    episodes_per_map: int = 1,
    camera: bool = False,
    label_fn: Callable[[EpisodeRecording], float] | None = None,
    base_factory: Callable[[RoughTerrainNavEnv], Any] | None = None,
) -> dict:
    """Evaluate a trained run on held-out maps (deterministic policy, the run's env settings).

    A residual speed policy (``config.json`` names its ``base``) runs on the base ``base_factory(env)`` builds on
    each map's env (:class:`~stability_nav.rl.residual.ResidualSpeedPolicy`); other runs take no base.

    Returns:
        See :func:`evaluate_controller`.
    """
    model, cfg = load_run(run_dir)
    base = cfg.get("base")
    if (base is None) != (base_factory is None):
        raise ConfigError(
            f"Run {str(run_dir)!r} is a residual speed policy on the base {base!r}; evaluate it with that base "
            "(base_factory=..., e.g. experiments/rl/run.py for its arms)."
            if base_factory is None
            else f"Run {str(run_dir)!r} has no base controller (config.json: base), but a base_factory was passed."
        )
    kw = run_env_kwargs(cfg)
    if base is None:
        return evaluate_controller(model, kw, map_seeds, episodes_per_map, camera, label_fn)
    fraction = cfg.get("min_fraction", MIN_FRACTION)

    def policy_for_env(env):
        return ResidualSpeedPolicy(model, base_factory(env), fraction)

    return evaluate_controller(None, kw, map_seeds, episodes_per_map, camera, label_fn, policy_for_env)


def run_env_kwargs(cfg: dict) -> dict:
    """The env keyword arguments of a run's ``config.json`` (without its map seeds)."""
    kw = {**cfg.get("env_kwargs", {}), "map_size_m": cfg["map_size_m"], "cost_weight": cfg["cost_weight"]}
    kw["max_episode_seconds"] = cfg["max_episode_seconds"]
    return kw


def evaluate_controller(
    policy,
    env_kwargs: dict,
    map_seeds: Sequence[int] = (1000, 1001, 1002, 1003),
    episodes_per_map: int = 1,
    camera: bool = False,
    label_fn: Callable[[EpisodeRecording], float] | None = None,
    policy_for_env: Callable[[RoughTerrainNavEnv], Any] | None = None,
) -> dict:
    """Evaluate any ``policy`` with SB3's ``predict(obs, deterministic)`` (a :class:`NavPolicy`, a
    :class:`~stability_nav.rl.controllers.GoalSeeker`) on the maps ``map_seeds`` of RoughTerrainNav-v0.

    Args:
        policy: The controller, on raw observations; None with ``policy_for_env``.
        env_kwargs: Env keyword arguments (without ``map_seed`` and ``camera``).
        map_seeds: Held-out map seeds, one env each.
        episodes_per_map: Episodes per map (reset seeds 0, 1, ...).
        camera: Render the label camera; needs ``label_fn`` (EpisodeRecording -> C3).
        policy_for_env: ``env -> policy``, built on each map's env instead of one ``policy`` for all: a controller
            that reads the env itself (e.g. :class:`~stability_nav.planners.env_tracking.PlannedPathController`).

    Returns:
        ``{"episodes": [per-episode dicts], "summary": {metric: mean over episodes}}``; ``time_to_goal_s`` is the
        mean over successful episodes (NaN if none).
    """
    seeds = [check_seed("map_seeds", s) for s in map_seeds]
    if not seeds:
        raise ConfigError("map_seeds is empty; pass at least one held-out map seed.")
    if camera and label_fn is None:
        raise ConfigError("camera=True needs a label_fn (EpisodeRecording -> C3) to turn frames into C3.")
    if (policy is None) == (policy_for_env is None):
        raise ConfigError("Pass either a policy or a policy_for_env (env -> policy), not both or neither.")
    episodes = []
    for ms in map_seeds:
        env = RoughTerrainNavEnv(map_seed=int(ms), camera=camera, **env_kwargs)
        act = policy if policy_for_env is None else policy_for_env(env)
        for k in range(episodes_per_map):
            episodes.append({"map_seed": int(ms), **run_episode(env, act, seed=k, label_fn=label_fn)})
        env.close()
    keys = [k for k in episodes[0] if k not in ("map_seed", "end")]
    summary = {k: _finite_mean([e.get(k, np.nan) for e in episodes]) for k in keys if k != "time_to_goal_s"}
    ttg = [e["time_to_goal_s"] for e in episodes if e["success"]]
    summary["time_to_goal_s"] = float(np.mean(ttg)) if ttg else float("nan")
    summary["success_rate"] = summary.pop("success")
    ends = [e["end"] for e in episodes]
    summary.update({f"end_{k}": ends.count(k) / len(ends) for k in ("goal", "rollover", "out_of_arena", "time_limit")})
    return {"episodes": episodes, "summary": summary}


__all__ = [
    "END_WORDS",
    "NavPolicy",
    "Rollout",
    "default_c3_max",
    "describe_end",
    "episode_end",
    "evaluate_controller",
    "evaluate_policy",
    "RUN_CONFIG_KEYS",
    "load_run",
    "run_env_kwargs",
    "run_observation_parts",
    "rollout",
    "run_episode",
    "sb3_class",
]
