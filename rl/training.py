"""PPO (stable-baselines3), PPO-Lagrangian and SAC on RoughTerrainNav-v0: training with logs and learning curves.

>>> cfg = TrainConfig(cost_weight=1.0, timesteps=30_000, seed=0)
>>> train_policy(cfg, "runs/w1_s0")                 # policy.zip, config.json, curves.csv, logs/ (CSV, TB)
>>> train_policy(TrainConfig(algo="sac", cost_weight=1.0, timesteps=30_000), "runs/sac_w1_s0")   # off-policy
>>> cfg = TrainConfig(lagrangian=LagrangianConfig(cost_limit=10.0), timesteps=30_000, seed=0)
>>> train_policy(cfg, "runs/limit10_s0")            # ... and lagrangian.csv (the multiplier per rollout)
>>> ev = evaluate_policy("runs/w1_s0", map_seeds=(1000, 1001), label_fn=None)

Two ways the cost enters: a fixed weight in the reward (``cost_weight``: SB3's PPO on ``reward - weight x
cost``, or SB3's SAC on the same reward with ``algo="sac"``) or a limit on the mean episode cost (``lagrangian``:
:class:`~stability_nav.rl.lagrangian.PPOLagrangian` on the reward alone, its multiplier learnt; PPO only). The env
computes its cost with the shipped estimator in every arm (``cost_weight`` 0 only takes it out of the reward),
so ``predicted_instability`` is measured the same way for every policy. Evaluation:
:mod:`stability_nav.rl.evaluation`.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from stability_nav.envs import NAV_ENV_IMPORT_ID
from stability_nav.envs.nav_env import RoughTerrainNavEnv, check_arena, observation_parts
from stability_nav.errors import ConfigError
from stability_nav.io.outputs import staged_output
from stability_nav.limits import check_seed
from stability_nav.rl.residual import MIN_FRACTION, FullSpeed, ResidualSpeed, check_min_fraction

if TYPE_CHECKING:
    from stability_nav.rl.lagrangian import LagrangianConfig

POLICY_FILE = "policy.zip"
CONFIG_FILE = "config.json"
CURVES_FILE = "curves.csv"
#: The multiplier and the mean episode cost per rollout of a PPO-Lagrangian run.
LAGRANGIAN_FILE = "lagrangian.csv"
#: Entries of a run folder (its earlier results, replaced by a new run).
RUN_FILES = (POLICY_FILE, CONFIG_FILE, CURVES_FILE, LAGRANGIAN_FILE, "logs")
#: How the sub-envs of a run are vectorised: SB3's ``DummyVecEnv`` (one process) or ``SubprocVecEnv``.
VEC_ENVS = ("dummy", "subproc")
#: The learners: SB3's on-policy PPO (with ``lagrangian``: PPO-Lagrangian) and its off-policy SAC.
ALGOS = ("ppo", "sac")
#: The warm start's teacher :class:`TrainConfig` names by default, GoalSeeker (built by the training code; any other
#: teacher needs a ``teacher_factory``).
DEFAULT_TEACHER = "goal_seeker"
#: The teacher of a residual speed policy (``TrainConfig.base``): the base controller as it is (speed fraction 1).
BASE_TEACHER = "base"


@dataclass(frozen=True)
class TrainConfig:
    """One PPO or SAC run.

    Attributes:
        algo: The learner, one of :data:`ALGOS`: ``"ppo"`` (SB3 PPO; PPO-Lagrangian with ``lagrangian``) or
            ``"sac"`` (SB3 SAC, off-policy, on the same env and reward; the ``sac_*`` settings). SAC takes the cost
            through ``cost_weight`` only: a ``lagrangian`` constraint with SAC is refused.
        cost_weight: The env's ``cost_weight`` (reward minus weight x predicted instability).
        lagrangian: Train :class:`~stability_nav.rl.lagrangian.PPOLagrangian` with this constraint (a limit on
            the mean episode sum of the predicted instability, ``cost_limit``) instead of PPO; needs
            ``cost_weight`` 0 (the cost enters through the constraint only). None: SB3's PPO.
        cost_warmup: Fraction of ``timesteps`` over which the weight rises linearly from 0 to ``cost_weight``
            (set at the start of each rollout); 0 = the full weight from the first step. A warm-up lets the
            policy first learn to reach the goal before the cost shapes how.
            With SAC the replay buffer keeps each reward at the weight it was collected with.
        timesteps: Env steps of training (10 Hz control: 10 steps = 1 s driven).
        seed: Seed of PPO and of the envs.
        map_seeds: Training maps (one drawn per episode); evaluate on other seeds.
        map_size_m: Side of the generated maps (m).
        max_episode_seconds: Episode time limit (s).
        n_envs: Sub-envs (env ``i`` seeded ``seed + i``).
        vec_env: ``"dummy"``: the sub-envs step one after another in this process; ``"subproc"``: one process
            each (SB3 ``SubprocVecEnv``, started with ``spawn``), the same run as ``"dummy"`` for the same seed
            and ``n_envs``.
        normalize: Train on running-mean-normalised observations and rewards (SB3 ``VecNormalize``, as the RL
            Zoo does for MuJoCo tasks; the map patch's heights are centimetres beside goal distances of metres).
            The observation statistics are frozen into ``config.json`` (``obs_norm``) and applied by
            :class:`NavPolicy` wherever the policy runs. SAC normalises observations only (its replay buffer keeps
            the raw observations and rewards and normalises each sampled batch with the current statistics).
        warm_start: Before PPO, clone :class:`~stability_nav.rl.controllers.GoalSeeker` (a scripted go-to-goal
            controller) into the policy and fit the critic to its returns at ``cost_weight``
            (:func:`~stability_nav.rl.warm_start.warm_start`; with ``lagrangian`` also the cost critic to their
            discounted costs), from ``demo_episodes`` noisy teacher episodes on
            the training maps (their env steps are extra to ``timesteps`` and recorded as ``demo_steps``). With a
            warm start the rewards are not normalised (the critic is fitted to raw returns); observations are.
            With SAC: :func:`~stability_nav.rl.warm_start.warm_start_sac` (the actor's mean clones the teacher,
            both Q critics are fitted to the returns of the executed demonstration actions, and the demonstration
            transitions pre-fill the replay buffer, standing in for ``sac_learning_starts``: updates start at once).
        demo_episodes: Teacher episodes of the warm start.
        teacher: Name of the warm start's teacher, recorded in ``config.json``: ``"goal_seeker"`` (the default,
            :class:`~stability_nav.rl.controllers.GoalSeeker`), or any other name for a teacher the caller builds
            and passes to :func:`train_policy` as ``teacher_factory`` (e.g. a planner that tracks its path, which
            the application layer composes: this package does not import the planners).
        demo_action_noise: Std of the Gaussian noise on the teacher's executed actions (DART).
        warm_start_log_std: The policy's log std after cloning (-1: std 0.37 in action units; SAC: of the Gaussian
            before its tanh squashing, the actor's log-std output fitted to it).
        n_steps, batch_size, n_epochs, ent_coef: PPO settings.
        sde_sample_freq: PPO's exploration. None: SB3's default, Gaussian noise drawn anew at every step. A whole
            number: generalised state-dependent exploration (gSDE, SB3's ``use_sde``; Raffin et al. 2021): the
            action's noise is a linear function of the policy's last hidden layer whose weights are drawn anew every
            ``sde_sample_freq`` env steps (-1: once per rollout), so the perturbation stays consistent for a while
            instead of averaging out within the few tenths of a second the robot's speed takes to follow a command.
            With ``warm_start`` its scale is set so that the action's std over the demonstrations is
            ``exp(warm_start_log_std)``, as without it.
        learning_rate, gamma: Settings of both learners (SB3's defaults for SAC too: 3e-4; 0.99).
        sac_buffer_size: SAC's replay buffer (transitions; about 1.2 kB each with the default observation, so
            100 000 hold 120 MB; SB3's default 10^6 would hold 1.2 GB).
        sac_learning_starts: Env steps of uniformly random actions before SAC's first update (SB3 default 100;
            1000 here: an episode is up to 250 steps). Not applied with ``warm_start``.
        sac_batch_size: Minibatch of each SAC gradient step (SB3 default 256).
        sac_tau: Soft update of the target critics (SB3 default 0.005).
        sac_train_freq: Env steps (per sub-env) between SAC updates (SB3 default 1).
        sac_gradient_steps: Gradient steps per update (SB3 default 1).
        sac_ent_coef: Entropy coefficient: ``"auto"`` (learnt from 1.0 towards the target entropy -2, SB3's
            default), ``"auto_X"`` (learnt from X > 0) or a fixed number > 0.
        sac_net_arch: Hidden layers of SAC's actor and of each of its two critics (SB3 default 256 x 256).
        base: Name of the base controller a residual speed policy scales (:mod:`~stability_nav.rl.residual`:
            the base steers, the policy's one action sets the speed fraction), recorded in ``config.json``; the
            caller builds the base and passes ``base_factory`` to :func:`train_policy` (and to
            :func:`~stability_nav.rl.evaluation.evaluate_policy`). Needs PPO and the teacher ``"base"`` (the
            warm start clones the base at full speed). None: the policy's actions drive the env directly.
        min_fraction: A residual speed policy's slowest speed fraction (of action -1), in (0, 1).
        env_kwargs: Further keyword arguments of the env, e.g. ``terrain_obs="sensed"`` (the range sensor's view of
            the terrain instead of the map's truth; a near-to-far model as its checkpoint path, so the run's
            ``config.json`` can hold it).
    """

    algo: str = "ppo"
    cost_weight: float = 0.0
    lagrangian: LagrangianConfig | None = None
    cost_warmup: float = 0.0
    timesteps: int = 30_000
    seed: int = 0
    map_seeds: tuple[int, ...] = tuple(range(8))
    map_size_m: float = 15.0
    max_episode_seconds: float = 30.0
    n_envs: int = 1
    vec_env: str = "dummy"
    normalize: bool = True
    warm_start: bool = False
    demo_episodes: int = 24
    teacher: str = DEFAULT_TEACHER
    demo_action_noise: float = 0.3
    warm_start_log_std: float = -1.0
    n_steps: int = 1024
    batch_size: int = 64
    n_epochs: int = 10
    learning_rate: float = 3e-4
    gamma: float = 0.99
    ent_coef: float = 0.0
    sde_sample_freq: int | None = None
    sac_buffer_size: int = 100_000
    sac_learning_starts: int = 1000
    sac_batch_size: int = 256
    sac_tau: float = 0.005
    sac_train_freq: int = 1
    sac_gradient_steps: int = 1
    sac_ent_coef: str | float = "auto"
    sac_net_arch: tuple[int, ...] = (256, 256)
    base: str | None = None
    min_fraction: float = MIN_FRACTION
    env_kwargs: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not math.isfinite(self.cost_weight) or self.cost_weight < 0:
            raise ConfigError(f"cost_weight must be finite and >= 0, got {self.cost_weight!r}.")
        if not (math.isfinite(self.cost_warmup) and 0.0 <= self.cost_warmup <= 1.0):
            raise ConfigError(f"cost_warmup must be a fraction in [0, 1], got {self.cost_warmup!r}.")
        if self.timesteps < 1 or self.n_envs < 1:
            raise ConfigError(f"timesteps and n_envs must be >= 1, got {self.timesteps!r}, {self.n_envs!r}.")
        if self.vec_env not in VEC_ENVS:
            raise ConfigError(f"vec_env must be one of {VEC_ENVS}, got {self.vec_env!r}.")
        self._check_algo()
        self._check_sde()
        self._check_base()
        if self.warm_start and self.demo_episodes < 1:
            raise ConfigError(f"demo_episodes must be >= 1 with warm_start, got {self.demo_episodes!r}.")
        if not (math.isfinite(self.demo_action_noise) and self.demo_action_noise >= 0):
            raise ConfigError(f"demo_action_noise must be finite and >= 0, got {self.demo_action_noise!r}.")
        if not math.isfinite(self.warm_start_log_std):
            raise ConfigError(f"warm_start_log_std must be finite, got {self.warm_start_log_std!r}.")
        for s in self.map_seeds:
            check_seed("map_seeds", s)
        kw = self.env_kwargs
        check_arena(self.map_size_m, kw.get("map_resolution_m", 0.1), kw.get("surface_cell_m", 0.05))
        observation_parts(terrain_obs=kw.get("terrain_obs", "oracle"), near2far=kw.get("near2far") is not None)

    def _check_lagrangian(self) -> None:
        from stability_nav.rl.lagrangian import LagrangianConfig

        if not isinstance(self.lagrangian, LagrangianConfig):
            raise ConfigError(f"lagrangian must be a LagrangianConfig or None, got {type(self.lagrangian).__name__}.")
        if self.cost_weight != 0:
            raise ConfigError(
                f"A cost limit and a cost weight exclude each other (cost_weight {self.cost_weight!r} with "
                f"cost_limit {self.lagrangian.cost_limit!r}); set the cost weight to 0."
            )

    def _check_sde(self) -> None:
        freq = self.sde_sample_freq
        if freq is not None and (isinstance(freq, bool) or not isinstance(freq, int) or not (freq >= 1 or freq == -1)):
            raise ConfigError(f"sde_sample_freq must be None, -1 or a whole number >= 1, got {freq!r}.")
        if freq is not None and self.algo != "ppo":
            raise ConfigError(
                f"sde_sample_freq is PPO's state-dependent exploration; algo {self.algo!r} has none here."
            )

    def _check_base(self) -> None:
        if self.base is None:
            if self.teacher == BASE_TEACHER:
                raise ConfigError(
                    f"The teacher {BASE_TEACHER!r} is a residual policy's base; name the base (base=...)."
                )
            return
        if not (isinstance(self.base, str) and self.base):
            raise ConfigError(f"base must be the base controller's name or None, got {self.base!r}.")
        if self.algo != "ppo":
            raise ConfigError(
                f"A residual speed policy (base {self.base!r}) trains with algo 'ppo', not {self.algo!r}."
            )
        if self.teacher != BASE_TEACHER:
            raise ConfigError(
                f"A residual speed policy (base {self.base!r}) warm-starts from its base: teacher {BASE_TEACHER!r}, "
                f"not {self.teacher!r}."
            )
        check_min_fraction(self.min_fraction)

    def _check_algo(self) -> None:
        if self.algo not in ALGOS:
            raise ConfigError(f"algo must be one of {ALGOS}, got {self.algo!r}.")
        if self.lagrangian is not None:
            self._check_lagrangian()
        self._check_sac()

    def _check_sac(self) -> None:
        if self.algo == "sac" and self.lagrangian is not None:
            raise ConfigError(
                f"A cost limit (cost_limit {self.lagrangian.cost_limit!r}) trains PPO-Lagrangian, which SAC has no "
                "counterpart of here; pass a cost weight with algo 'sac', or algo 'ppo' for the limit."
            )
        ints = {
            "sac_buffer_size": self.sac_buffer_size,
            "sac_batch_size": self.sac_batch_size,
            "sac_train_freq": self.sac_train_freq,
            "sac_gradient_steps": self.sac_gradient_steps,
        }
        for name, value in {**ints, "sac_learning_starts": self.sac_learning_starts}.items():
            low = 0 if name == "sac_learning_starts" else 1
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ConfigError(f"{name} must be a whole number >= {low}, got {value!r}.")
        if not (isinstance(self.sac_tau, (int, float)) and 0.0 < self.sac_tau <= 1.0):
            raise ConfigError(f"sac_tau must be in (0, 1], got {self.sac_tau!r}.")
        if not sac_ent_coef_ok(self.sac_ent_coef):
            raise ConfigError(
                f"sac_ent_coef must be 'auto', 'auto_X' or a number, X and the number finite and > 0; got "
                f"{self.sac_ent_coef!r}."
            )
        arch = self.sac_net_arch
        if not (
            isinstance(arch, (tuple, list))
            and arch
            and all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in arch)
        ):
            raise ConfigError(f"sac_net_arch must be a non-empty tuple of layer widths >= 1, got {arch!r}.")

    def env_config(self) -> dict:
        return {
            "map_seed": list(self.map_seeds),
            "map_size_m": self.map_size_m,
            "cost_weight": self.cost_weight,
            "max_episode_seconds": self.max_episode_seconds,
            **self.env_kwargs,
        }


def sac_ent_coef_ok(value) -> bool:
    """Whether ``value`` is an entropy coefficient SB3's SAC takes: ``"auto"``, ``"auto_X"`` or a number > 0 (X too)."""
    if isinstance(value, str):
        if value == "auto":
            return True
        if not value.startswith("auto_"):
            return False
        try:
            value = float(value[len("auto_") :])
        except ValueError:
            return False
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    return math.isfinite(value) and value > 0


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


def train_policy(cfg: TrainConfig, out_dir: str | Path, teacher_factory=None, base_factory=None) -> Path:
    """Train PPO, PPO-Lagrangian or SAC (``cfg.algo``); writes ``policy.zip``, ``config.json``, ``curves.csv``,
    ``logs/`` and, for PPO-Lagrangian, ``lagrangian.csv`` (:func:`write_lagrangian_history`) in ``out_dir``.

    The run is written into a staging folder and swapped in as ``out_dir`` only once ``policy.zip`` exists
    (:func:`~stability_nav.io.outputs.staged_output`): a failed or interrupted run leaves ``out_dir`` as it was.
    Earlier results in ``out_dir`` are replaced.

    Args:
        cfg: The run.
        out_dir: The run folder.
        teacher_factory: ``env -> controller`` (``action(obs) -> (2,)``) of the warm start's teacher, built on the
            env the demonstrations are collected in; needed when ``cfg.teacher`` is neither
            :data:`DEFAULT_TEACHER` nor :data:`BASE_TEACHER`, refused otherwise.
        base_factory: ``env -> controller`` of a residual speed policy's base (``cfg.base``), built on each
            training env (:class:`~stability_nav.rl.residual.ResidualSpeed`); needed with ``cfg.base``, refused
            without.

    Returns:
        The path of ``policy.zip``.

    Raises:
        ConfigError: a teacher other than GoalSeeker or the base without its factory, or a factory for either; a
            base without its factory, or a factory without a base.
    """
    built_by_caller = cfg.teacher not in (DEFAULT_TEACHER, BASE_TEACHER)
    if built_by_caller != (teacher_factory is not None):
        raise ConfigError(
            f"TrainConfig.teacher {cfg.teacher!r} needs a teacher_factory that builds it; pass one, or use the "
            f"teacher {DEFAULT_TEACHER!r}."
            if teacher_factory is None
            else f"A teacher_factory was passed, but TrainConfig.teacher is {cfg.teacher!r}; name its teacher."
        )
    if (cfg.base is None) != (base_factory is None):
        raise ConfigError(
            f"TrainConfig.base {cfg.base!r} needs a base_factory that builds the base controller; pass one."
            if base_factory is None
            else "A base_factory was passed, but TrainConfig.base is None; name the base (base=...)."
        )
    results = [Path(out_dir) / n for n in RUN_FILES]
    with staged_output(out_dir, kind="dir", overwrite=True, results=results, required=(POLICY_FILE,)) as out:
        _train_into(cfg, out, teacher_factory, base_factory)
    return Path(out_dir) / POLICY_FILE


def make_training_env(cfg: TrainConfig, base_factory=None):
    """The run's SB3 vector env: ``n_envs`` sub-envs (``vec_env``), each a
    :class:`~stability_nav.rl.residual.ResidualSpeed` on ``base_factory`` with ``cfg.base``, VecNormalize'd with
    ``normalize`` (rewards too for PPO without a warm start)."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    subproc = cfg.vec_env == "subproc"
    venv = make_vec_env(
        NAV_ENV_IMPORT_ID,  # the package's id: spawned workers import stability_nav.envs before making it
        n_envs=cfg.n_envs,
        seed=cfg.seed,
        env_kwargs=cfg.env_config(),
        wrapper_class=None if cfg.base is None else ResidualSpeed,
        wrapper_kwargs=None if cfg.base is None else {"base_factory": base_factory, "min_fraction": cfg.min_fraction},
        vec_env_cls=SubprocVecEnv if subproc else DummyVecEnv,
        vec_env_kwargs={"start_method": "spawn"} if subproc else None,
    )
    if subproc:
        venv = _float32_rewards(venv)
    if cfg.normalize:
        norm_reward = cfg.algo == "ppo" and not cfg.warm_start
        venv = VecNormalize(venv, norm_obs=True, norm_reward=norm_reward, gamma=cfg.gamma)
    return venv


def _float32_rewards(venv):
    """``venv`` handing rewards on as float32, as ``DummyVecEnv`` does (``SubprocVecEnv``: float64), so that the
    reward normalisation, and with it the run, is the same bit for bit in both."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class Float32Rewards(VecEnvWrapper):
        def reset(self):
            return self.venv.reset()

        def step_wait(self):
            obs, rewards, dones, infos = self.venv.step_wait()
            return obs, np.asarray(rewards, np.float32), dones, infos

    return Float32Rewards(venv)


def _algorithm(cfg: TrainConfig):
    """SB3's PPO, or PPOLagrangian with the run's constraint."""
    from stable_baselines3 import PPO

    if cfg.lagrangian is None:
        return PPO
    from functools import partial

    from stability_nav.rl.lagrangian import PPOLagrangian

    return partial(PPOLagrangian, lagrangian=cfg.lagrangian)


def peak_rss_mb() -> float:
    """The process's peak resident memory so far (MB; ``ru_maxrss``, since the process started)."""
    import resource

    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)


def write_lagrangian_history(history: list[dict], path: Path) -> None:
    """The multiplier per rollout as CSV: ``timesteps, lambda, ep_cost, episodes`` (ep_cost empty: no episode)."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["timesteps", "lambda", "ep_cost", "episodes"])
        for h in history:
            cost = "" if math.isnan(h["ep_cost"]) else h["ep_cost"]
            w.writerow([h["timesteps"], h["lambda"], cost, h["episodes"]])


def make_model(cfg: TrainConfig, venv):
    """The run's untrained SB3 model on ``venv``: PPO (PPO-Lagrangian) or SAC, as ``cfg.algo`` says."""
    common = {"learning_rate": cfg.learning_rate, "gamma": cfg.gamma, "seed": cfg.seed, "device": "cpu", "verbose": 0}
    if cfg.algo == "sac":
        from stable_baselines3 import SAC

        return SAC(
            "MlpPolicy",
            venv,
            buffer_size=cfg.sac_buffer_size,
            learning_starts=0 if cfg.warm_start else cfg.sac_learning_starts,  # the demonstrations stand in
            batch_size=cfg.sac_batch_size,
            tau=cfg.sac_tau,
            train_freq=cfg.sac_train_freq,
            gradient_steps=cfg.sac_gradient_steps,
            ent_coef=cfg.sac_ent_coef,
            policy_kwargs={"net_arch": list(cfg.sac_net_arch)},
            **common,
        )
    return _algorithm(cfg)(
        "MlpPolicy",
        venv,
        n_steps=cfg.n_steps,
        batch_size=cfg.batch_size,
        n_epochs=cfg.n_epochs,
        ent_coef=cfg.ent_coef,
        **({} if cfg.sde_sample_freq is None else {"use_sde": True, "sde_sample_freq": cfg.sde_sample_freq}),
        **common,
    )


def _train_into(cfg: TrainConfig, out: Path, teacher_factory=None, base_factory=None) -> None:
    from stable_baselines3.common.logger import configure

    venv = make_training_env(cfg, base_factory)
    model = make_model(cfg, venv)
    model.set_logger(configure(str(out / "logs"), log_formats()))
    (out / CONFIG_FILE).write_text(json.dumps({**asdict(cfg), "log_formats": log_formats()}, indent=2))
    t0 = time.perf_counter()
    model.set_random_seed(cfg.seed)  # global RNGs as the seed says, whatever this process ran before
    warm = _warm_start(cfg, model, venv, teacher_factory, base_factory) if cfg.warm_start else None
    model.set_random_seed(cfg.seed)
    callbacks = [_episode_callback(out / CURVES_FILE)]
    if cfg.cost_warmup > 0 and cfg.cost_weight > 0:
        callbacks.append(_warmup_callback(cfg.cost_weight, cfg.cost_warmup * cfg.timesteps))
    model.learn(total_timesteps=cfg.timesteps, callback=callbacks)
    model.save(out / POLICY_FILE)
    venv.close()
    meta = json.loads((out / CONFIG_FILE).read_text())
    meta["train_wall_s"] = round(time.perf_counter() - t0, 1)
    meta["peak_rss_mb"] = peak_rss_mb()
    if cfg.lagrangian is not None:
        write_lagrangian_history(model.lagrangian_history, out / LAGRANGIAN_FILE)
        meta["lagrangian_multiplier"] = model.lagrangian_multiplier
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


def _warm_start(cfg: TrainConfig, model, venv, teacher_factory=None, base_factory=None) -> dict:
    """Clone the teacher (GoalSeeker, ``teacher_factory(env)``, or a residual policy's base at full speed) into
    ``model`` from demonstrations on the training maps (TrainConfig.warm_start)."""
    from stability_nav.rl.controllers import GoalSeeker
    from stability_nav.rl.warm_start import collect_demonstrations, warm_start, warm_start_sac

    env = RoughTerrainNavEnv(**cfg.env_config())
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x5EED]))
    try:
        if cfg.base is not None:
            env, teacher = ResidualSpeed(env, base_factory, cfg.min_fraction), FullSpeed()
        else:
            teacher = GoalSeeker() if teacher_factory is None else teacher_factory(env)
        demos = collect_demonstrations(env, teacher, cfg.demo_episodes, rng, cfg.demo_action_noise)
    finally:
        env.close()
    norm = venv if cfg.normalize else None  # the VecNormalize wrapper
    shift = {} if cfg.lagrangian is None else {"cost_offset": cfg.lagrangian.cost_offset}  # PPO-Lagrangian only
    fit = (warm_start_sac if cfg.algo == "sac" else warm_start)(
        model,
        demos,
        cfg.cost_weight,
        cfg.gamma,
        vec_normalize=norm,
        log_std=cfg.warm_start_log_std,
        seed=cfg.seed,
        **shift,
    )
    return {
        **fit,
        "demo_steps": len(demos),
        "demo_terminated_fraction": float(demos.terminal.sum() / demos.episode_end.sum()),
    }


__all__ = [
    "ALGOS",
    "BASE_TEACHER",
    "CONFIG_FILE",
    "DEFAULT_TEACHER",
    "CURVES_FILE",
    "LAGRANGIAN_FILE",
    "POLICY_FILE",
    "VEC_ENVS",
    "TrainConfig",
    "log_formats",
    "make_model",
    "peak_rss_mb",
    "make_training_env",
    "sac_ent_coef_ok",
    "train_policy",
    "write_lagrangian_history",
]
