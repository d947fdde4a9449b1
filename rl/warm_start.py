"""Warm-starting PPO or SAC from demonstrations of a scripted go-to-goal controller (behaviour cloning).

PPO from a random initialisation needs of the order of 10^5 env steps before it reliably reaches goals on
RoughTerrainNav-v0 (experiments/rl/results.md, "Reading these numbers"), which is hours per run on one CPU
core. Both arms of the RL experiment therefore start from the same kind of policy: one that already drives to
the goal, cloned from :class:`GoalSeeker`. PPO then only has to learn how the cost changes *how* it drives
(speed, route).

>>> demos = collect_demonstrations(env, GoalSeeker(), episodes=24, rng=np.random.default_rng(0))
>>> warm_start(model, demos, cost_weight=0.2, gamma=0.99, vec_normalize=venv)   # actor + critic + obs stats
>>> warm_start_sac(sac, demos, cost_weight=0.2, gamma=0.99, vec_normalize=venv)  # ... + the replay buffer

The demonstrations follow DART (Laskey et al., 2017): the executed action is the teacher's plus Gaussian noise,
the recorded label is the teacher's clean action, so the clone also sees, and learns to recover from, states off
the teacher's own path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from stability_nav.errors import ConfigError
from stability_nav.rl.controllers import GoalSeeker


@dataclass(frozen=True)
class Demonstrations:
    """Teacher episodes on RoughTerrainNav-v0, one row per env step.

    Attributes:
        obs: (N, D) float32 raw observations the teacher acted on.
        actions: (N, 2) float32 the teacher's clean actions (the labels).
        base_reward: (N,) the env's reward without the cost term (``reward - reward_cost``).
        cost: (N,) ``info["cost"]``, the predicted instability (0 before the first full window).
        episode_end: (N,) bool, True on the last step of an episode.
        terminal: (N,) bool, True where that last step terminated (goal, rollover, left the arena): no bootstrap.
        executed: (N, 2) float32 the actions executed (the teacher's plus the DART noise, clipped to [-1, 1]), or
            None; what an off-policy learner's replay buffer needs.
        next_obs: (N, D) float32 the raw observation after each step (the terminal one at an episode's end), or
            None.
    """

    obs: np.ndarray
    actions: np.ndarray
    base_reward: np.ndarray
    cost: np.ndarray
    episode_end: np.ndarray
    terminal: np.ndarray
    executed: np.ndarray | None = None
    next_obs: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    def returns(self, cost_weight: float, gamma: float) -> np.ndarray:
        """(N,) discounted return from each step to its episode's end, reward = base - cost_weight x cost.

        A time-limit end is treated as terminal (no value to bootstrap from); demonstrations end at the goal.
        """
        return self.discounted(self.base_reward - float(cost_weight) * self.cost, gamma)

    def cost_returns(self, gamma: float, offset: float = 0.0) -> np.ndarray:
        """(N,) discounted sum of the cost minus ``offset`` from each step to its episode's end (as :meth:`returns`;
        ``offset``: a per-step limit, as PPO-Lagrangian's ``constraint="step_mean"`` shifts the cost)."""
        return self.discounted(np.asarray(self.cost, np.float64) - offset, gamma)

    def discounted(self, r: np.ndarray, gamma: float) -> np.ndarray:
        """(N,) ``G_t = r_t + gamma G_{t+1}`` of per-step values ``r`` (N,) within each episode."""
        r = np.asarray(r, np.float64)
        out = np.empty_like(r)
        ends = np.flatnonzero(self.episode_end)
        starts = np.concatenate([[0], ends[:-1] + 1])
        for a, b in zip(starts, ends + 1, strict=True):  # per episode: G_t = r_t + gamma G_{t+1}, reversed IIR
            out[a:b] = lfilter([1.0], [1.0, -gamma], r[a:b][::-1])[::-1]
        return out


def collect_demonstrations(
    env, teacher, episodes: int, rng: np.random.Generator, action_noise: float = 0.3
) -> Demonstrations:
    """Run ``episodes`` noisy teacher episodes (DART) in ``env`` (a RoughTerrainNav-v0 instance).

    Args:
        env: The environment (its own map seeds; each reset is seeded from ``rng``).
        teacher: The controller whose clean actions are recorded (``action(obs)``, the env's action shape: (2,) for
            GoalSeeker, (1,) for a residual speed policy's :class:`~stability_nav.rl.residual.FullSpeed`).
        episodes: Number of episodes (>= 1).
        rng: Draws the reset seeds and the action noise.
        action_noise: Standard deviation of the Gaussian noise added to the executed action (action units).
    """
    if episodes < 1:
        raise ConfigError(f"episodes must be >= 1, got {episodes!r}.")
    if not (math.isfinite(action_noise) and action_noise >= 0):
        raise ConfigError(f"action_noise must be finite and >= 0, got {action_noise!r}.")
    keys = ("obs", "actions", "base_reward", "cost", "episode_end", "terminal", "executed", "next_obs")
    rows: dict[str, list] = {k: [] for k in keys}
    for _ in range(int(episodes)):
        obs, _ = env.reset(seed=int(rng.integers(2**31 - 1)))
        done = False
        while not done:
            clean = teacher.action(obs)
            executed = np.clip(clean + rng.normal(0.0, action_noise, np.shape(clean)), -1.0, 1.0).astype(np.float32)
            next_obs, reward, term, trunc, info = env.step(executed)
            done = bool(term or trunc)
            for k, v in (
                ("obs", obs),
                ("actions", clean),
                ("base_reward", reward - info["reward_cost"]),
                ("cost", info["cost"]),
                ("episode_end", done),
                ("terminal", bool(term)),
                ("executed", executed),
                ("next_obs", next_obs),
            ):
                rows[k].append(v)
            obs = next_obs
    return Demonstrations(
        obs=np.asarray(rows["obs"], np.float32),
        actions=np.asarray(rows["actions"], np.float32),
        base_reward=np.asarray(rows["base_reward"], np.float64),
        cost=np.asarray(rows["cost"], np.float64),
        episode_end=np.asarray(rows["episode_end"], bool),
        terminal=np.asarray(rows["terminal"], bool),
        executed=np.asarray(rows["executed"], np.float32),
        next_obs=np.asarray(rows["next_obs"], np.float32),
    )


def warm_start(
    model,
    demos: Demonstrations,
    cost_weight: float,
    gamma: float,
    vec_normalize=None,
    epochs: int = 40,
    batch_size: int = 256,
    learning_rate: float = 1e-3,
    log_std: float = -1.0,
    weight_decay: float = 1e-4,
    seed: int = 0,
    cost_offset: float = 0.0,
) -> dict[str, float]:
    """Clone the teacher into an SB3 PPO ``model`` in place: actor mean, critic, exploration and obs statistics.

    The actor's Gaussian mean is fitted to the teacher's actions and the critic to the demonstrations' discounted
    returns at ``cost_weight`` (mean-squared errors, AdamW with ``weight_decay``, minibatches of ``batch_size``
    for ``epochs`` passes); then the policy's log standard deviation is set to ``log_std`` (-1: std 0.37 of the
    [-1, 1] action range), small enough not to destroy the clone in PPO's first rollouts. With ``vec_normalize`` (the
    training env's ``VecNormalize``) its observation statistics are first set to the demonstrations' mean and
    variance (variance floored at 1e-4), and the networks are fitted on the demonstrations as its
    ``normalize_obs`` will hand observations to the policy during training. A policy with a cost critic
    (:class:`~stability_nav.rl.lagrangian.CostActorCriticPolicy`: ``predict_costs``) has it fitted as well, to the
    discounted costs (:meth:`Demonstrations.cost_returns`), each step's cost minus ``cost_offset`` (the limit of
    a per-step-mean constraint, whose cost critic sees the cost so shifted; 0 for the episode sum).

    Returns:
        ``{"actor_mse": ..., "critic_mse": ..., "return_std": ...}`` after fitting, and ``cost_critic_mse``,
        ``cost_return_std`` with a cost critic.
    """
    import torch

    x = _set_obs_stats(vec_normalize, demos)
    policy = model.policy
    dev = policy.device
    obs_t = torch.as_tensor(x, dtype=torch.float32, device=dev)
    act_t = torch.as_tensor(demos.actions, dtype=torch.float32, device=dev)
    ret = demos.returns(cost_weight, gamma)
    ret_t = torch.as_tensor(ret, dtype=torch.float32, device=dev).unsqueeze(1)
    predict_costs = getattr(policy, "predict_costs", None)
    cost_ret = demos.cost_returns(gamma, cost_offset)
    cost_t = torch.as_tensor(cost_ret, dtype=torch.float32, device=dev).unsqueeze(1)
    params = [p for name, p in policy.named_parameters() if name != "log_std"]
    opt = torch.optim.AdamW(params, lr=learning_rate, weight_decay=weight_decay)
    gen = torch.Generator().manual_seed(int(seed))
    n = len(demos)
    policy.set_training_mode(True)
    for _ in range(int(epochs)):
        for idx in torch.randperm(n, generator=gen).split(int(batch_size)):
            mean = policy.get_distribution(obs_t[idx]).distribution.mean
            loss = torch.nn.functional.mse_loss(mean, act_t[idx])
            loss = loss + torch.nn.functional.mse_loss(policy.predict_values(obs_t[idx]), ret_t[idx])
            if predict_costs is not None:
                loss = loss + torch.nn.functional.mse_loss(predict_costs(obs_t[idx]), cost_t[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    policy.set_training_mode(False)
    with torch.no_grad():
        policy.log_std.fill_(_log_std_for(policy, obs_t, float(log_std)))
        actor = torch.nn.functional.mse_loss(policy.get_distribution(obs_t).distribution.mean, act_t).item()
        critic = torch.nn.functional.mse_loss(policy.predict_values(obs_t), ret_t).item()
        fit = {"actor_mse": actor, "critic_mse": critic, "return_std": float(ret.std())}
        if predict_costs is not None:
            fit["cost_critic_mse"] = torch.nn.functional.mse_loss(predict_costs(obs_t), cost_t).item()
            fit["cost_return_std"] = float(cost_ret.std())
    return fit


def _log_std_for(policy, obs, log_std: float) -> float:
    """The value of the policy's ``log_std`` parameter that gives its actions the std ``exp(log_std)``.

    Plain Gaussian exploration: ``log_std`` itself. State-dependent exploration (``policy.use_sde``, SB3's gSDE
    with ``full_std``): the action's variance is ``sum_j latent_j^2 exp(2 log_std_j)`` over the actor's last hidden
    layer, so a uniform parameter ``c`` gives std ``exp(c) |latent|``; ``c`` is chosen for the root-mean-square
    ``|latent|`` over ``obs`` (the demonstrations, as the policy sees them).
    """
    import torch

    if not getattr(policy, "use_sde", False):
        return log_std
    with torch.no_grad():
        features = policy.extract_features(obs, policy.pi_features_extractor)
        latent = policy.mlp_extractor.forward_actor(features)
        rms = float(latent.pow(2).sum(dim=1).mean().sqrt())
    return log_std - math.log(max(rms, 1e-6))


def _set_obs_stats(vec_normalize, demos: Demonstrations) -> np.ndarray:
    """Set ``vec_normalize``'s observation statistics to the demonstrations' (variance floored at 1e-4) and return
    the demonstrations' observations as the policy will see them (float64 raw ones without ``vec_normalize``)."""
    x = demos.obs.astype(np.float64)
    if vec_normalize is None:
        return x
    rms = vec_normalize.obs_rms
    # a floor on the variance: a feature constant in the demonstrations must not blow up later ones
    rms.mean, rms.var, rms.count = x.mean(axis=0), np.maximum(x.var(axis=0), 1e-4), float(len(x))
    return vec_normalize.normalize_obs(demos.obs)


def fill_replay_buffer(buffer, demos: Demonstrations, cost_weight: float) -> int:
    """Add the demonstrations' transitions (raw observations, executed actions, reward at ``cost_weight``) to an
    SB3 ``ReplayBuffer`` of ``buffer.n_envs`` sub-envs, ``n_envs`` rows per ``add``; a time-limit end is stored
    as a truncation (``TimeLimit.truncated``: bootstrapped), a terminal one as done.

    Returns:
        The number of transitions added (the demonstrations' rows, less the remainder of a division by ``n_envs``).
    """
    if demos.executed is None or demos.next_obs is None:
        raise ConfigError("The demonstrations lack executed actions and next observations; collect them again.")
    n_envs = int(buffer.n_envs)
    n = len(demos) // n_envs * n_envs
    reward = (demos.base_reward - float(cost_weight) * demos.cost).astype(np.float32)
    truncated = demos.episode_end & ~demos.terminal
    for a in range(0, n, n_envs):
        b = a + n_envs
        infos = [{"TimeLimit.truncated": bool(t)} for t in truncated[a:b]]
        buffer.add(demos.obs[a:b], demos.next_obs[a:b], demos.executed[a:b], reward[a:b], demos.episode_end[a:b], infos)
    return n


def warm_start_sac(
    model,
    demos: Demonstrations,
    cost_weight: float,
    gamma: float,
    vec_normalize=None,
    epochs: int = 40,
    batch_size: int = 256,
    learning_rate: float = 1e-3,
    log_std: float = -1.0,
    weight_decay: float = 1e-4,
    seed: int = 0,
) -> dict[str, float]:
    """Clone the teacher into an SB3 SAC ``model`` in place: actor, both Q critics, obs statistics, replay buffer.

    The counterpart of :func:`warm_start` for an off-policy learner. The actor's squashed mean ``tanh(mu(s))`` (the
    deterministic action) is fitted to the teacher's clean actions and its log-std output to ``log_std`` (before
    the squashing); both critics ``Q(s, a)`` are fitted, at the *executed* noisy actions, to the demonstrations'
    discounted returns at ``cost_weight`` (Monte-Carlo, as the PPO critic), and the target critics are set to
    them; mean-squared errors, AdamW with ``weight_decay``, minibatches of ``batch_size`` for ``epochs`` passes.
    ``vec_normalize`` is treated as in :func:`warm_start`. Then the demonstration transitions are added to the
    replay buffer (:func:`fill_replay_buffer`), so SAC's first updates sample the teacher's driving.

    Returns:
        ``{"actor_mse": ..., "log_std_mse": ..., "critic_mse": ..., "return_std": ..., "buffer_transitions": ...}``
        after fitting (``critic_mse``: the mean of the two critics').
    """
    import torch

    x = _set_obs_stats(vec_normalize, demos)
    if demos.executed is None:
        raise ConfigError("The demonstrations lack executed actions; collect them again.")
    actor, critic = model.actor, model.critic
    dev = model.device
    obs_t = torch.as_tensor(x, dtype=torch.float32, device=dev)
    act_t = torch.as_tensor(demos.actions, dtype=torch.float32, device=dev)
    exe_t = torch.as_tensor(demos.executed, dtype=torch.float32, device=dev)
    ret = demos.returns(cost_weight, gamma)
    ret_t = torch.as_tensor(ret, dtype=torch.float32, device=dev).unsqueeze(1)
    params = [*actor.parameters(), *critic.parameters()]
    opt = torch.optim.AdamW(params, lr=learning_rate, weight_decay=weight_decay)
    gen = torch.Generator().manual_seed(int(seed))

    def losses(idx) -> tuple:
        mean, log_sd, _ = actor.get_action_dist_params(obs_t[idx])
        act = torch.nn.functional.mse_loss(torch.tanh(mean), act_t[idx])
        sd = torch.nn.functional.mse_loss(log_sd, torch.full_like(log_sd, float(log_std)))
        qs = critic(obs_t[idx], exe_t[idx])
        q = sum(torch.nn.functional.mse_loss(qi, ret_t[idx]) for qi in qs) / len(qs)
        return act, sd, q

    model.policy.set_training_mode(True)
    for _ in range(int(epochs)):
        for idx in torch.randperm(len(demos), generator=gen).split(int(batch_size)):
            loss = sum(losses(idx))
            opt.zero_grad()
            loss.backward()
            opt.step()
    model.policy.set_training_mode(False)
    model.critic_target.load_state_dict(critic.state_dict())
    with torch.no_grad():
        act, sd, q = (v.item() for v in losses(torch.arange(len(demos))))
    added = fill_replay_buffer(model.replay_buffer, demos, cost_weight)
    return {
        "actor_mse": act,
        "log_std_mse": sd,
        "critic_mse": q,
        "return_std": float(ret.std()),
        "buffer_transitions": added,
    }


__all__ = [
    "Demonstrations",
    "GoalSeeker",
    "collect_demonstrations",
    "fill_replay_buffer",
    "warm_start",
    "warm_start_sac",
]
