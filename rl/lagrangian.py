"""PPO-Lagrangian on stable-baselines3's PPO: maximise the return subject to a limit on the episode cost.

The constrained problem ``max_pi J_r(pi) s.t. J_c(pi) <= cost_limit`` (``J_c``: the mean undiscounted sum of
``info["cost"]`` over an episode; on RoughTerrainNav-v0 the predicted instability of each step) is solved as
OmniSafe's PPOLag does, through its Lagrangian ``J_r - lambda (J_c - cost_limit)``:

- **Constraint** (``LagrangianConfig.constraint``). ``"episode_sum"`` (OmniSafe's): ``J_c`` is the episode's
  summed cost. ``"step_mean"``: ``J_c`` is the episode's mean cost per step, and the cost critic and its advantage
  see each step's cost minus the limit, ``c_t - cost_limit``, whose episode sum is <= 0 exactly when the episode's
  mean is within the limit. Under the sum a slower, longer episode pays for every extra step even on harmless
  ground; under the mean a step below the limit counts in the constraint's favour, so slowing where the cost is
  high and not elsewhere is what lowers it (the mean is what a window-averaged score such as camera C3 measures).
- **Multiplier.** ``lambda >= 0`` starts at ``lambda_init``. After each rollout, ``J_c`` is the mean over the
  episodes that ended in it, and ``lambda`` takes one step on the loss ``-lambda (J_c - cost_limit)``: with
  ``lambda_optimizer="adam"`` (OmniSafe's default) one Adam step (betas 0.9 / 0.999, eps 1e-8, as
  ``torch.optim.Adam``), with ``"sgd"`` plain gradient ascent ``lambda <- lambda + lambda_lr (J_c - cost_limit)``;
  then ``lambda`` is clipped to ``[0, lambda_max]``. A rollout in which no episode ended leaves it unchanged.
  So ``lambda`` rises while the constraint is violated and falls to 0 while it holds with slack.
- **Cost critic.** :class:`CostActorCriticPolicy` is SB3's ``ActorCriticPolicy`` with a separate cost value
  network ``V_c`` (an MLP of the value network's sizes on the same features, its own output). The cost
  advantage ``A_c`` is GAE over the per-step costs (the PPO's ``gamma`` and ``gae_lambda``; a time-limit end is
  bootstrapped with ``V_c`` of its final observation, as SB3 does for the reward); ``V_c`` is fitted to the
  cost returns after every PPO update (``n_epochs`` passes of ``batch_size`` minibatches, MSE, the policy's
  optimiser, gradient norm clipped to ``max_grad_norm``).
- **Policy.** PPO's clipped surrogate on the combined advantage ``(A_r - lambda A_c) / (1 + lambda)``, with
  ``A_r`` standardised over the rollout and ``A_c`` centred (OmniSafe's ``standardized_adv_r`` /
  ``standardized_adv_c``); SB3 then normalises each minibatch's advantages as usual (``normalize_advantage``).
  The reward critic is PPO's own, on the env's reward: give the env no cost term in its reward
  (RoughTerrainNav-v0: ``cost_weight=0``), the constraint is the only way the cost enters.

The multiplier and ``J_c`` (the mean over the rollout's ended episodes) are logged per rollout (SB3 logger keys
``lagrangian/lambda``, ``lagrangian/ep_cost``, ``lagrangian/episodes``, ``lagrangian/cost_limit``;
``train/cost_value_loss``) and kept in :attr:`PPOLagrangian.lagrangian_history` (one dict per rollout:
``timesteps``, ``lambda``, ``ep_cost`` (``J_c``), ``episodes``). ``save`` / ``load`` keep the configuration,
the multiplier with its Adam moments, the history and the cost critic; a plain ``PPO.load`` of the zip also works
(for prediction). Deterministic for a seed: the only random draws besides SB3's are the cost critic's
minibatches, from a generator seeded with the model's seed (re-seeded by ``set_random_seed``).

>>> model = PPOLagrangian("MlpPolicy", venv, lagrangian=LagrangianConfig(cost_limit=10.0), seed=0)
>>> model.learn(20_000)
>>> model.lagrangian_multiplier, model.lagrangian_history[-1]["ep_cost"]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from stability_nav.errors import ConfigError

#: Adam's constants for the multiplier (``torch.optim.Adam``'s defaults, as OmniSafe uses them).
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8
#: The multiplier's optimisers: OmniSafe's Adam step, or plain gradient ascent.
LAMBDA_OPTIMIZERS = ("adam", "sgd")
#: What the limit bounds: each episode's summed cost (OmniSafe's), or its mean cost per step.
CONSTRAINTS = ("episode_sum", "step_mean")


@dataclass(frozen=True)
class LagrangianConfig:
    """The constraint and its multiplier.

    Attributes:
        cost_limit: Largest allowed mean episode cost (>= 0): with ``constraint="episode_sum"`` the undiscounted sum
            of ``info[cost_key]`` per episode (OmniSafe's default limit is 25), with ``"step_mean"`` its mean per
            step.
        constraint: One of :data:`CONSTRAINTS` (see the module docstring).
        lambda_init: Initial multiplier (>= 0; OmniSafe: 0.001).
        lambda_lr: Step size of the multiplier's update (> 0; OmniSafe: 0.035 with Adam).
        lambda_optimizer: ``"adam"`` (one Adam step per rollout on ``-lambda (J_c - cost_limit)``) or ``"sgd"``
            (``lambda += lambda_lr (J_c - cost_limit)``).
        lambda_max: Upper bound of the multiplier (None: none).
        cost_key: The ``info`` key holding each step's cost.
    """

    cost_limit: float = 25.0
    constraint: str = "episode_sum"
    lambda_init: float = 0.001
    lambda_lr: float = 0.035
    lambda_optimizer: str = "adam"
    lambda_max: float | None = None
    cost_key: str = "cost"

    def __post_init__(self) -> None:
        for name in ("cost_limit", "lambda_init"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"{name} must be a finite number >= 0, got {v!r}.")
        if isinstance(self.lambda_lr, bool) or not (math.isfinite(self.lambda_lr) and self.lambda_lr > 0):
            raise ConfigError(f"lambda_lr must be finite and > 0, got {self.lambda_lr!r}.")
        if self.constraint not in CONSTRAINTS:
            raise ConfigError(f"constraint must be one of {CONSTRAINTS}, got {self.constraint!r}.")
        if self.lambda_optimizer not in LAMBDA_OPTIMIZERS:
            raise ConfigError(f"lambda_optimizer must be one of {LAMBDA_OPTIMIZERS}, got {self.lambda_optimizer!r}.")
        top = self.lambda_max
        if top is not None and not (math.isfinite(top) and top >= self.lambda_init):
            raise ConfigError(f"lambda_max must be None or finite and >= lambda_init, got {top!r}.")
        if not (isinstance(self.cost_key, str) and self.cost_key):
            raise ConfigError(f"cost_key must be a non-empty string, got {self.cost_key!r}.")

    @property
    def cost_offset(self) -> float:
        """What each step's cost is lowered by before the cost critic sees it: the limit with
        ``constraint="step_mean"`` (an episode sum <= 0 then means a mean within the limit), else 0."""
        return self.cost_limit if self.constraint == "step_mean" else 0.0


@dataclass(frozen=True)
class LagrangeMultiplier:
    """The multiplier's state: its value and the Adam moments of its updates.

    Attributes:
        value: lambda (>= 0).
        m, v: Adam's first and second moment estimates of the gradient ``-(J_c - cost_limit)``.
        steps: Updates taken.
    """

    value: float
    m: float = 0.0
    v: float = 0.0
    steps: int = 0

    def update(self, ep_cost: float, cfg: LagrangianConfig) -> LagrangeMultiplier:
        """The state after one update with the mean episode cost ``ep_cost`` (see the module docstring)."""
        grad = -(float(ep_cost) - cfg.cost_limit)  # d/dlambda of -lambda (J_c - cost_limit)
        if cfg.lambda_optimizer == "sgd":
            return replace(self, value=self._clip(self.value - cfg.lambda_lr * grad, cfg), steps=self.steps + 1)
        b1, b2 = ADAM_BETAS
        t = self.steps + 1
        m = b1 * self.m + (1.0 - b1) * grad
        v = b2 * self.v + (1.0 - b2) * grad * grad
        step = cfg.lambda_lr * (m / (1.0 - b1**t)) / (math.sqrt(v / (1.0 - b2**t)) + ADAM_EPS)
        return LagrangeMultiplier(value=self._clip(self.value - step, cfg), m=m, v=v, steps=t)

    @staticmethod
    def _clip(value: float, cfg: LagrangianConfig) -> float:
        top = math.inf if cfg.lambda_max is None else cfg.lambda_max
        return float(min(max(value, 0.0), top))


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    episode_starts: np.ndarray,
    last_values: np.ndarray,
    last_dones: np.ndarray,
    gamma: float,
    gae_lambda: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation over one rollout, as SB3's ``RolloutBuffer`` computes it.

    Args:
        rewards: (T, N) per-step rewards (here: costs), time-limit bootstraps included.
        values: (T, N) value estimates of the observations the steps started from.
        episode_starts: (T, N) whether each step's observation began an episode.
        last_values: (N,) value of the observation after the last step.
        last_dones: (N,) whether the last step ended its episode.
        gamma, gae_lambda: Discount and GAE lambda.

    Returns:
        ``(advantages, returns)``, both (T, N) float32; ``returns = advantages + values``.
    """
    n_steps = rewards.shape[0]
    adv = np.zeros_like(rewards, dtype=np.float64)
    last = np.zeros(rewards.shape[1:], np.float64)
    for t in reversed(range(n_steps)):
        if t == n_steps - 1:
            not_done, next_values = 1.0 - np.asarray(last_dones, np.float64), np.asarray(last_values, np.float64)
        else:
            not_done, next_values = 1.0 - np.asarray(episode_starts[t + 1], np.float64), values[t + 1]
        delta = rewards[t] + gamma * next_values * not_done - values[t]
        last = delta + gamma * gae_lambda * not_done * last
        adv[t] = last
    return adv.astype(np.float32), (adv + values).astype(np.float32)


class CostActorCriticPolicy(ActorCriticPolicy):
    """SB3's ``ActorCriticPolicy`` with a cost value network ``cost_net`` (see the module docstring).

    ``cost_net`` is an MLP with the value network's hidden sizes (``net_arch["vf"]``, 64 x 64 by default) and
    activation, on the value network's features; orthogonal initialisation as SB3's value network (gain sqrt(2),
    output gain 1). The actor and reward critic are built, and initialised, exactly as in ``ActorCriticPolicy``.
    """

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        arch = self.net_arch["vf"] if isinstance(self.net_arch, dict) else list(self.net_arch)
        self.cost_net = th.nn.Sequential(*create_mlp(self.features_dim, 1, arch, self.activation_fn))
        if self.ortho_init:
            self.cost_net.apply(lambda m: self.init_weights(m, gain=math.sqrt(2)))
            self.init_weights(self.cost_net[-1], gain=1.0)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def predict_costs(self, obs: th.Tensor) -> th.Tensor:
        """(B, 1) cost values of a batch of (preprocessed-as-SB3) observations."""
        features = super(ActorCriticPolicy, self).extract_features(obs, self.vf_features_extractor)
        return self.cost_net(features)


class _CostTap(VecEnvWrapper):
    """The training env, passed through, keeping per step the costs, the ends and the time-limit final states."""

    def __init__(self, venv: VecEnv, cost_key: str) -> None:
        super().__init__(venv)
        self.cost_key = cost_key
        self.costs: list[np.ndarray] = []
        self.dones: list[np.ndarray] = []
        self.timeouts: list[tuple[int, int, np.ndarray]] = []  # (step, env, final observation)

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        step = len(self.costs)
        if any(self.cost_key not in info for info in infos):
            raise ConfigError(
                f"PPOLagrangian needs info[{self.cost_key!r}] from every step; the training env does not give it "
                "(set LagrangianConfig.cost_key to the env's cost key)."
            )
        self.costs.append(np.array([float(info[self.cost_key]) for info in infos]))
        self.dones.append(np.asarray(dones, bool).copy())
        for j, info in enumerate(infos):
            final = info.get("terminal_observation")
            if dones[j] and final is not None and info.get("TimeLimit.truncated", False):
                self.timeouts.append((step, j, final))
        return obs, rewards, dones, infos


class PPOLagrangian(PPO):
    """PPO with a Lagrange multiplier on the mean episode cost (see the module docstring).

    Args:
        policy: ``"MlpPolicy"`` (:class:`CostActorCriticPolicy`) or a subclass of it.
        env: The training env (its steps' ``info`` must hold the cost).
        lagrangian: The constraint (default :class:`LagrangianConfig`).
        **kwargs: Everything else of SB3's ``PPO``.
    """

    policy_aliases = {"MlpPolicy": CostActorCriticPolicy}

    def __init__(self, policy, env, lagrangian: LagrangianConfig | None = None, **kwargs) -> None:
        self.lagrangian = LagrangianConfig() if lagrangian is None else lagrangian
        if not isinstance(self.lagrangian, LagrangianConfig):
            raise ConfigError(f"lagrangian must be a LagrangianConfig, got {type(lagrangian).__name__}.")
        self.lagrange = LagrangeMultiplier(value=self.lagrangian.lambda_init)
        self.lagrangian_history: list[dict] = []
        self._ep_cost: np.ndarray | None = None
        self._ep_steps: np.ndarray | None = None
        self._cost_rng: np.random.Generator | None = None
        self._cost_batch: tuple[th.Tensor, th.Tensor] | None = None
        super().__init__(policy, env, **kwargs)

    @property
    def lagrangian_multiplier(self) -> float:
        """The current lambda."""
        return self.lagrange.value

    def _setup_model(self) -> None:
        super()._setup_model()
        if not isinstance(self.policy, CostActorCriticPolicy):
            raise ConfigError(
                f"PPOLagrangian needs a CostActorCriticPolicy ('MlpPolicy'), got {type(self.policy).__name__}."
            )
        if isinstance(self.observation_space, spaces.Dict):
            raise ConfigError("PPOLagrangian takes Box or Discrete observations, not a Dict space.")
        self._cost_rng = np.random.default_rng(self.seed)

    def set_random_seed(self, seed: int | None = None) -> None:
        super().set_random_seed(seed)
        self._cost_rng = np.random.default_rng(seed)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_ep_cost", "_ep_steps", "_cost_rng", "_cost_batch"]

    def _setup_learn(
        self, total_timesteps, callback=None, reset_num_timesteps=True, tb_log_name="run", progress_bar=False
    ):
        fresh = reset_num_timesteps or self._last_obs is None or self._ep_cost is None
        out = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if fresh:  # the envs were reset: every episode starts now
            self._ep_cost = np.zeros(self.env.num_envs)
            self._ep_steps = np.zeros(self.env.num_envs)
        return out

    def collect_rollouts(self, env, callback, rollout_buffer, n_rollout_steps: int) -> bool:
        tap = _CostTap(env, self.lagrangian.cost_key)
        if not super().collect_rollouts(tap, callback, rollout_buffer, n_rollout_steps):
            return False
        costs, dones = np.stack(tap.costs), np.stack(tap.dones)
        ep_costs = self._finished_episode_costs(costs, dones)
        self._update_multiplier(ep_costs)
        costs = costs - self.lagrangian.cost_offset
        adv_c = self._cost_advantages(rollout_buffer, costs, tap.timeouts)
        adv_r = rollout_buffer.advantages
        adv_r = (adv_r - adv_r.mean()) / (adv_r.std() + 1e-8)
        lam = self.lagrange.value
        rollout_buffer.advantages = ((adv_r - lam * (adv_c - adv_c.mean())) / (1.0 + lam)).astype(np.float32)
        return True

    def _finished_episode_costs(self, costs: np.ndarray, dones: np.ndarray) -> list[float]:
        """``J_c`` of each episode that ended in this rollout (its summed cost, or its mean per step with
        ``constraint="step_mean"``); running sums carry the others to the next one."""
        finished: list[float] = []
        per_step = self.lagrangian.constraint == "step_mean"
        for c, d in zip(costs, dones, strict=True):
            self._ep_cost += c
            self._ep_steps += 1
            ended = self._ep_cost[d] / self._ep_steps[d] if per_step else self._ep_cost[d]
            finished.extend(ended.tolist())
            self._ep_cost[d], self._ep_steps[d] = 0.0, 0.0
        return finished

    def _update_multiplier(self, ep_costs: list[float]) -> None:
        jc = float(np.mean(ep_costs)) if ep_costs else math.nan
        if ep_costs:
            self.lagrange = self.lagrange.update(jc, self.lagrangian)
        row = {"timesteps": int(self.num_timesteps), "lambda": self.lagrange.value, "ep_cost": jc}
        self.lagrangian_history.append({**row, "episodes": len(ep_costs)})
        self.logger.record("lagrangian/lambda", self.lagrange.value)
        self.logger.record("lagrangian/ep_cost", jc)
        self.logger.record("lagrangian/episodes", len(ep_costs))
        self.logger.record("lagrangian/cost_limit", self.lagrangian.cost_limit)

    def _cost_values(self, obs: np.ndarray) -> np.ndarray:
        with th.no_grad():
            tensor = self.policy.obs_to_tensor(obs)[0]
            return self.policy.predict_costs(tensor).cpu().numpy().ravel()

    def _cost_advantages(self, buffer, costs: np.ndarray, timeouts) -> np.ndarray:
        """(T, N) cost advantages of the rollout; keeps the observations and cost returns for the cost critic."""
        n_steps, n_envs = costs.shape
        obs = buffer.observations.reshape(n_steps * n_envs, *buffer.obs_shape)
        values = self._cost_values(obs).reshape(n_steps, n_envs)
        costs = costs.copy()
        for step, j, final in timeouts:  # a time-limit end is not terminal: bootstrap with V_c(final state)
            costs[step, j] += self.gamma * self._cost_values(final[None])[0]
        last = self._cost_values(self._last_obs)
        starts, last_dones = buffer.episode_starts, self._last_episode_starts
        adv, returns = gae(costs, values, starts, last, last_dones, self.gamma, self.gae_lambda)
        self._cost_batch = (self.policy.obs_to_tensor(obs)[0], th.as_tensor(returns.reshape(-1), device=self.device))
        return adv

    def train(self) -> None:
        super().train()
        self._train_cost_critic()

    def _train_cost_critic(self) -> None:
        obs, target = self._cost_batch
        policy, n = self.policy, len(target)
        policy.set_training_mode(True)
        losses = []
        for _ in range(self.n_epochs):
            order = th.as_tensor(self._cost_rng.permutation(n), device=self.device)
            for idx in order.split(self.batch_size):
                loss = th.nn.functional.mse_loss(policy.predict_costs(obs[idx]).flatten(), target[idx])
                policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(policy.cost_net.parameters(), self.max_grad_norm)
                policy.optimizer.step()
                losses.append(loss.item())
        policy.set_training_mode(False)
        self.logger.record("train/cost_value_loss", float(np.mean(losses)))


__all__ = [
    "ADAM_BETAS",
    "ADAM_EPS",
    "CONSTRAINTS",
    "LAMBDA_OPTIMIZERS",
    "CostActorCriticPolicy",
    "LagrangeMultiplier",
    "LagrangianConfig",
    "PPOLagrangian",
    "gae",
]
