"""PPO (stable-baselines3) on RoughTerrainNav-v0: training with logs and learning curves, and evaluation.

>>> cfg = TrainConfig(cost_weight=1.0, timesteps=30_000, seed=0)
>>> train_policy(cfg, "runs/w1_s0")                 # policy.zip, config.json, curves.csv, logs/ (CSV, TB)
>>> ev = evaluate_policy("runs/w1_s0", map_seeds=(1000, 1001), label_fn=None)

The env computes its cost with the shipped estimator in both arms (``cost_weight`` 0 only takes it out of the
reward), so ``predicted_instability`` is measured the same way for every policy. Camera C3: evaluation passes
``label_fn(EpisodeRecording) -> float``, e.g. :func:`episode_c3`, which imports the C3 labeller
(``stability_nav.estimator.labels``) on call; the environment and the simulator never import it.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from stability_nav.envs import NAV_ENV_IMPORT_ID
from stability_nav.envs.nav_env import METRIC_KEYS, EpisodeRecording, RoughTerrainNavEnv
from stability_nav.errors import ConfigError, MissingFileError

POLICY_FILE = "policy.zip"
CONFIG_FILE = "config.json"
CURVES_FILE = "curves.csv"


@dataclass(frozen=True)
class TrainConfig:
    """One PPO run.

    Attributes:
        cost_weight: The env's ``cost_weight`` (reward minus weight x predicted instability).
        cost_warmup: Fraction of ``timesteps`` over which the weight rises linearly from 0 to ``cost_weight``
            (set at the start of each rollout); 0 = the full weight from the first step. A warm-up lets the
            policy first learn to reach the goal before the cost shapes how.
        timesteps: Env steps of training (10 Hz control: 10 steps = 1 s driven).
        seed: Seed of PPO and of the envs.
        map_seeds: Training maps (one drawn per episode); evaluate on other seeds.
        map_size_m: Side of the generated maps (m).
        max_episode_seconds: Episode time limit (s).
        n_envs: Sub-envs of the DummyVecEnv (one process).
        normalize: Train on running-mean-normalised observations and rewards (SB3 ``VecNormalize``, as the RL
            Zoo does for MuJoCo tasks; the map patch's heights are centimetres beside goal distances of metres).
            The observation statistics are frozen into ``config.json`` (``obs_norm``) and applied by
            :class:`NavPolicy` wherever the policy runs.
        warm_start: Before PPO, clone :class:`~stability_nav.envs.warm_start.GoalSeeker` (a scripted go-to-goal
            controller) into the policy and fit the critic to its returns at ``cost_weight``
            (:func:`~stability_nav.envs.warm_start.warm_start`), from ``demo_episodes`` noisy teacher episodes on
            the training maps (their env steps are extra to ``timesteps`` and recorded as ``demo_steps``). With a
            warm start the rewards are not normalised (the critic is fitted to raw returns); observations are.
        demo_episodes: Teacher episodes of the warm start.
        demo_action_noise: Std of the Gaussian noise on the teacher's executed actions (DART).
        warm_start_log_std: The policy's log std after cloning (-1: std 0.37 in action units).
        n_steps, batch_size, n_epochs, learning_rate, gamma, ent_coef: PPO settings.
        env_kwargs: Further keyword arguments of the env.
    """

    cost_weight: float = 0.0
    cost_warmup: float = 0.0
    timesteps: int = 30_000
    seed: int = 0
    map_seeds: tuple[int, ...] = tuple(range(8))
    map_size_m: float = 15.0
    max_episode_seconds: float = 30.0
    n_envs: int = 1
    normalize: bool = True
    warm_start: bool = False
    demo_episodes: int = 24
    demo_action_noise: float = 0.3
    warm_start_log_std: float = -1.0
    n_steps: int = 1024
    batch_size: int = 64
    n_epochs: int = 10
    learning_rate: float = 3e-4
    gamma: float = 0.99
    ent_coef: float = 0.0
    env_kwargs: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not math.isfinite(self.cost_weight) or self.cost_weight < 0:
            raise ConfigError(f"cost_weight must be finite and >= 0, got {self.cost_weight!r}.")
        if not (math.isfinite(self.cost_warmup) and 0.0 <= self.cost_warmup <= 1.0):
            raise ConfigError(f"cost_warmup must be a fraction in [0, 1], got {self.cost_warmup!r}.")
        if self.timesteps < 1 or self.n_envs < 1:
            raise ConfigError(f"timesteps and n_envs must be >= 1, got {self.timesteps!r}, {self.n_envs!r}.")
        if self.warm_start and self.demo_episodes < 1:
            raise ConfigError(f"demo_episodes must be >= 1 with warm_start, got {self.demo_episodes!r}.")
        if not (math.isfinite(self.demo_action_noise) and self.demo_action_noise >= 0):
            raise ConfigError(f"demo_action_noise must be finite and >= 0, got {self.demo_action_noise!r}.")
        if not math.isfinite(self.warm_start_log_std):
            raise ConfigError(f"warm_start_log_std must be finite, got {self.warm_start_log_std!r}.")

    def env_config(self) -> dict:
        return {
            "map_seed": list(self.map_seeds),
            "map_size_m": self.map_size_m,
            "cost_weight": self.cost_weight,
            "max_episode_seconds": self.max_episode_seconds,
            **self.env_kwargs,
        }


def _warmup_callback(cost_weight: float, warmup_steps: float):
    """Sets every sub-env's cost weight to ``cost_weight * min(1, timesteps / warmup_steps)`` per rollout."""
    from stable_baselines3.common.callbacks import BaseCallback

    class CostWarmup(BaseCallback):
        def _on_rollout_start(self) -> None:
            w = cost_weight * min(1.0, self.num_timesteps / warmup_steps)
            self.training_env.env_method("set_cost_weight", w)
            self.logger.record("train/cost_weight", w)

        def _on_step(self) -> bool:
            return True

    return CostWarmup()


def _episode_callback(curves_path: Path):
    from stable_baselines3.common.callbacks import BaseCallback

    class EpisodeStats(BaseCallback):
        """Per finished episode: return, length, mean predicted instability, success -> curves.csv and logger."""

        def _on_training_start(self) -> None:
            n = self.training_env.num_envs
            self._ret, self._cost, self._nc, self._len = (np.zeros(n) for _ in range(4))
            self._fh = open(curves_path, "w", newline="")  # noqa: SIM115 (closed in _on_training_end)
            self._w = csv.writer(self._fh)
            self._w.writerow(["timesteps", "episode_return", "episode_steps", "mean_cost", "success", "wall_s"])
            self._t0 = time.perf_counter()
            self._recent: list[tuple[float, float, float]] = []

        def _on_step(self) -> bool:
            rewards, dones, infos = self.locals["rewards"], self.locals["dones"], self.locals["infos"]
            for i, info in enumerate(infos):
                self._ret[i] += rewards[i]
                self._len[i] += 1
                if info.get("cost_valid"):
                    self._cost[i] += info["cost"]
                    self._nc[i] += 1
                if dones[i]:
                    mean_cost = self._cost[i] / self._nc[i] if self._nc[i] else 0.0
                    ok = float(info.get("is_success", False))
                    row = [self.num_timesteps, self._ret[i], int(self._len[i]), mean_cost, ok]
                    self._w.writerow([*row, round(time.perf_counter() - self._t0, 1)])
                    self._recent = [*self._recent[-19:], (self._ret[i], mean_cost, ok)]
                    self._ret[i] = self._cost[i] = self._nc[i] = self._len[i] = 0.0
            if self._recent:
                r = np.array(self._recent)
                self.logger.record("episode/return_mean20", float(r[:, 0].mean()))
                self.logger.record("episode/cost_mean20", float(r[:, 1].mean()))
                self.logger.record("episode/success_rate20", float(r[:, 2].mean()))
            return True

        def _on_training_end(self) -> None:
            self._fh.close()

    return EpisodeStats()


def log_formats() -> list[str]:
    """SB3 logger formats: stdout (progress) and CSV, plus TensorBoard where the package is installed."""
    fmts = ["stdout", "csv"]
    if importlib.util.find_spec("tensorboard") is not None:
        fmts.append("tensorboard")
    return fmts


def train_policy(cfg: TrainConfig, out_dir: str | Path) -> Path:
    """Train PPO; writes ``policy.zip``, ``config.json``, ``curves.csv`` and ``logs/`` in ``out_dir``.

    Returns:
        The path of ``policy.zip``.
    """
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import configure

    out = Path(out_dir)
    venv = make_vec_env(NAV_ENV_IMPORT_ID, n_envs=cfg.n_envs, seed=cfg.seed, env_kwargs=cfg.env_config())
    out.mkdir(parents=True, exist_ok=True)  # after the envs: bad env settings leave no folder behind
    if cfg.normalize:
        from stable_baselines3.common.vec_env import VecNormalize

        venv = VecNormalize(venv, norm_obs=True, norm_reward=not cfg.warm_start, gamma=cfg.gamma)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=cfg.n_steps,
        batch_size=cfg.batch_size,
        n_epochs=cfg.n_epochs,
        learning_rate=cfg.learning_rate,
        gamma=cfg.gamma,
        ent_coef=cfg.ent_coef,
        seed=cfg.seed,
        device="cpu",
        verbose=0,
    )
    model.set_logger(configure(str(out / "logs"), log_formats()))
    (out / CONFIG_FILE).write_text(json.dumps({**asdict(cfg), "log_formats": log_formats()}, indent=2))
    t0 = time.perf_counter()
    model.set_random_seed(cfg.seed)  # global RNGs as the seed says, whatever this process ran before
    warm = _warm_start(cfg, model, venv) if cfg.warm_start else None
    model.set_random_seed(cfg.seed)
    callbacks = [_episode_callback(out / CURVES_FILE)]
    if cfg.cost_warmup > 0 and cfg.cost_weight > 0:
        callbacks.append(_warmup_callback(cfg.cost_weight, cfg.cost_warmup * cfg.timesteps))
    model.learn(total_timesteps=cfg.timesteps, callback=callbacks)
    model.save(out / POLICY_FILE)
    venv.close()
    meta = json.loads((out / CONFIG_FILE).read_text())
    meta["train_wall_s"] = round(time.perf_counter() - t0, 1)
    if warm is not None:
        meta["warm_start_fit"] = warm
        meta["demo_steps"] = warm["demo_steps"]
    if cfg.normalize:
        rms = venv.obs_rms
        meta["obs_norm"] = {
            "mean": rms.mean.tolist(),
            "var": rms.var.tolist(),
            "clip": float(venv.clip_obs),
            "epsilon": float(venv.epsilon),
        }
    (out / CONFIG_FILE).write_text(json.dumps(meta, indent=2))
    return out / POLICY_FILE


def _warm_start(cfg: TrainConfig, model, venv) -> dict:
    """Clone GoalSeeker into ``model`` from demonstrations on the training maps (TrainConfig.warm_start)."""
    from stability_nav.envs.warm_start import GoalSeeker, collect_demonstrations, warm_start

    env = RoughTerrainNavEnv(**cfg.env_config())
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x5EED]))
    try:
        demos = collect_demonstrations(env, GoalSeeker(), cfg.demo_episodes, rng, cfg.demo_action_noise)
    finally:
        env.close()
    norm = venv if cfg.normalize else None  # the VecNormalize wrapper
    fit = warm_start(
        model, demos, cfg.cost_weight, cfg.gamma, vec_normalize=norm, log_std=cfg.warm_start_log_std, seed=cfg.seed
    )
    return {
        **fit,
        "demo_steps": len(demos),
        "demo_terminated_fraction": float(demos.terminal.sum() / demos.episode_end.sum()),
    }


class NavPolicy:
    """A trained PPO policy with the observation normalisation it was trained with.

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
        from stable_baselines3 import PPO

        return cls(PPO.load(policy_zip, device="cpu"), config)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        if self._norm is None:
            return obs
        mean, std, clip = self._norm
        return np.clip((obs - mean) / std, -clip, clip).astype(np.float32)

    def predict(self, obs: np.ndarray, deterministic: bool = True):
        return self.model.predict(self.normalize(obs), deterministic=deterministic)


def load_run(run_dir: str | Path) -> tuple[NavPolicy, dict]:
    """``(NavPolicy, config dict)`` of a training run folder.

    Raises:
        MissingFileError: No ``policy.zip`` / ``config.json`` in ``run_dir``.
    """
    from stable_baselines3 import PPO

    run = Path(run_dir)
    for name in (POLICY_FILE, CONFIG_FILE):
        if not (run / name).is_file():
            raise MissingFileError(f"{str(run / name)!r} not found; train a policy first (stability-nav rl train).")
    cfg = json.loads((run / CONFIG_FILE).read_text())
    return NavPolicy(PPO.load(run / POLICY_FILE, device="cpu"), cfg), cfg


def run_episode(
    env: RoughTerrainNavEnv, policy, seed: int, label_fn: Callable[[EpisodeRecording], float] | None = None
) -> dict[str, float]:
    """One deterministic episode; per-episode means of the cost and of the physics metrics."""
    obs, _ = env.reset(seed=seed)
    costs, metrics, done, info = [], {k: [] for k in METRIC_KEYS}, False, {}
    while not done:
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, term, trunc, info = env.step(action)
        done = term or trunc
        if info["cost_valid"]:
            costs.append(info["cost"])
        for k in METRIC_KEYS:
            metrics[k].append(abs(info[k]) if k == "ltr" else info[k])
    success = bool(info["is_success"])
    out = {
        "end": episode_end(info, term),
        "success": float(success),
        "time_to_goal_s": info["time_s"] if success else float("nan"),
        "episode_s": info["time_s"],
        "predicted_instability": float(np.mean(costs)) if costs else float("nan"),
        "physics_error": float(bool(info["physics_error"])),
        **{f"mean_{'abs_ltr' if k == 'ltr' else k}": float(np.mean(v)) for k, v in metrics.items() if v},
        "min_ssm_m": float(np.min(metrics["ssm_m"])) if metrics["ssm_m"] else float("nan"),
    }
    if label_fn is not None:
        out["measured_c3"] = float(label_fn(env.episode_recording()))
    return out


def episode_end(info: dict, terminated: bool) -> str:
    """Why an episode ended: goal, rollover, out_of_arena, physics_error or time_limit."""
    if info["is_success"]:
        return "goal"
    if info["reward_rollover"] < 0:
        return "rollover"
    if info["reward_out_of_arena"] < 0:
        return "out_of_arena"
    if info["physics_error"]:
        return "physics_error"
    return "time_limit" if not terminated else "terminated"


def episode_c3(rec, c3_max: float | None = None) -> float:
    """Mean real C3 of an evaluation episode's scored windows (camera frames, marker behind the goal).

    Each window ending at ``rec.window_end_ns`` gets the paper's C3 (sum of distance-scaled circle crossings of
    its frames, coverage >= 0.8), divided by ``c3_max`` (the estimator's, so it is on the predicted scale);
    NaN when the marker was never seen well enough.
    """
    import numpy as np

    from stability_nav.errors import LabelError
    from stability_nav.estimator.labels.aruco import MarkerDetector
    from stability_nav.estimator.labels.c3 import DistanceInputs, PositionTrack, label_frames, window_c3
    from stability_nav.spec import WINDOW_SPEC

    if rec is None or not rec.sink.images or len(rec.window_end_ns) == 0:
        return float("nan")
    sink = rec.sink
    recording = sink.recording(source="RoughTerrainNav evaluation episode")
    track = PositionTrack(np.asarray(sink.odom_t, np.int64), np.asarray(sink.odom_pos, np.float64), "odom")
    distance = DistanceInputs(track=track, marker_position_m=np.asarray(rec.marker_position_m, np.float64))
    try:
        labels = label_frames(
            recording.images.frames(), MarkerDetector(rec.marker.dictionary, rec.marker.marker_id), distance=distance
        )
    except LabelError:
        return float("nan")
    span_ns = int(round((WINDOW_SPEC.length - 1) / WINDOW_SPEC.rate_hz * 1e9))
    c3, _ = window_c3(labels, rec.window_end_ns - span_ns, rec.window_end_ns)
    if not np.isfinite(c3).any():
        return float("nan")
    return float(np.nanmean(c3) / (c3_max or 1.0))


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
) -> dict:
    """Evaluate a trained run on held-out maps (deterministic policy, the run's env settings).

    Returns:
        See :func:`evaluate_controller`.
    """
    model, cfg = load_run(run_dir)
    return evaluate_controller(model, run_env_kwargs(cfg), map_seeds, episodes_per_map, camera, label_fn)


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
) -> dict:
    """Evaluate any ``policy`` with SB3's ``predict(obs, deterministic)`` (a :class:`NavPolicy`, a
    :class:`~stability_nav.envs.warm_start.GoalSeeker`) on the maps ``map_seeds`` of RoughTerrainNav-v0.

    Args:
        policy: The controller, on raw observations.
        env_kwargs: Env keyword arguments (without ``map_seed`` and ``camera``).
        map_seeds: Held-out map seeds, one env each.
        episodes_per_map: Episodes per map (reset seeds 0, 1, ...).
        camera: Render the label camera; needs ``label_fn`` (EpisodeRecording -> C3).

    Returns:
        ``{"episodes": [per-episode dicts], "summary": {metric: mean over episodes}}``; ``time_to_goal_s`` is the
        mean over successful episodes (NaN if none).
    """
    if camera and label_fn is None:
        raise ConfigError("camera=True needs a label_fn (EpisodeRecording -> C3) to turn frames into C3.")
    episodes = []
    for ms in map_seeds:
        env = RoughTerrainNavEnv(map_seed=int(ms), camera=camera, **env_kwargs)
        for k in range(episodes_per_map):
            episodes.append({"map_seed": int(ms), **run_episode(env, policy, seed=k, label_fn=label_fn)})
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
    "NavPolicy",
    "TrainConfig",
    "default_c3_max",
    "episode_c3",
    "evaluate_controller",
    "evaluate_policy",
    "load_run",
    "log_formats",
    "run_env_kwargs",
    "run_episode",
    "train_policy",
]
