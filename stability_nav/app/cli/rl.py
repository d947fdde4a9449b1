"""``stability-nav rl train`` and ``rl evaluate``: PPO or SAC on RoughTerrainNav-v0
(:mod:`stability_nav.rl.training`)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Optional

import typer

from stability_nav.app.cli.registry import add_command, new_group
from stability_nav.errors import ConfigError
from stability_nav.io.outputs import final_path, writes_output

#: What ``rl train`` writes into its run folder (policy.zip last: a run folder without it is never swapped in).
RUN_FILES = ("policy.zip", "config.json", "curves.csv", "lagrangian.csv", "logs")


def parse_seeds(text: str, option: str) -> list[int]:
    """Comma-separated seeds, each a whole number in ``[0, SEED_MAX]``; at least one."""
    from stability_nav.limits import SEED_MAX, check_seed

    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError as err:
        raise ConfigError(f"{option} must be comma-separated integers in [0, {SEED_MAX}], got {text!r}.") from err
    if not seeds:
        raise ConfigError(f"{option} is empty; pass at least one seed, e.g. 1000,1001.")
    return [check_seed(option, s) for s in seeds]


def _lagrangian(cost_limit, cost_weight: float, lambda_lr: float, constraint: str):
    """The run's ``LagrangianConfig`` from the options (None without ``--cost-limit``), bad values one ConfigError."""
    from stability_nav.rl.lagrangian import CONSTRAINTS, LagrangianConfig

    if constraint not in CONSTRAINTS:
        raise ConfigError(f"--constraint must be one of {', '.join(CONSTRAINTS)}, got {constraint!r}.")
    if constraint != "episode_sum" and cost_limit is None:
        raise ConfigError(f"--constraint {constraint} says what --cost-limit bounds; pass --cost-limit too.")
    if cost_limit is None:
        return None
    if cost_weight:
        raise ConfigError("--cost-limit and --cost-weight exclude each other; pass one of them.")
    if not math.isfinite(cost_limit) or cost_limit < 0:
        raise ConfigError(f"--cost-limit must be finite and >= 0, got {cost_limit!r}.")
    if not math.isfinite(lambda_lr) or lambda_lr <= 0:
        raise ConfigError(f"--lambda-lr must be finite and > 0, got {lambda_lr!r}.")
    return LagrangianConfig(cost_limit=cost_limit, lambda_lr=lambda_lr, constraint=constraint)


@writes_output("dir", results=RUN_FILES, required=("policy.zip",))
def train(
    out: Annotated[Path, typer.Option(help="Run folder to write (policy.zip, config.json, curves.csv, logs/).")],
    algo: Annotated[
        str,
        typer.Option(
            help="Learner: 'ppo' (SB3 PPO; PPO-Lagrangian with --cost-limit) or 'sac' (SB3 SAC, off-policy, with "
            "TrainConfig's sac_* defaults: 100 000-transition buffer, 1000 random steps, batch 256, 256x256)."
        ),
    ] = "ppo",
    cost_weight: Annotated[float, typer.Option(help="Weight of the predicted instability in the reward.")] = 0.0,
    cost_limit: Annotated[
        Optional[float],  # noqa: UP045 (typer reads the annotation)
        typer.Option(
            help="Train PPO-Lagrangian: limit on the predicted instability, its mean episode sum or, with "
            "--constraint step_mean, its mean per step (instead of --cost-weight)."
        ),
    ] = None,
    constraint: Annotated[
        str,
        typer.Option(
            help="What --cost-limit bounds: 'episode_sum' (the episode's summed cost, OmniSafe's) or 'step_mean' "
            "(its mean cost per step, which a slower, longer episode is not charged for)."
        ),
    ] = "episode_sum",
    lambda_lr: Annotated[
        float, typer.Option(help="Step size of the Lagrange multiplier's Adam update (with --cost-limit).")
    ] = 0.035,
    sde_sample_freq: Annotated[
        Optional[int],  # noqa: UP045 (typer reads the annotation)
        typer.Option(
            help="PPO with state-dependent exploration (gSDE): its noise weights drawn anew every this many steps "
            "(-1: once per rollout); without it, Gaussian noise drawn at every step."
        ),
    ] = None,
    timesteps: Annotated[int, typer.Option(min=1, help="Env steps of training (10 per simulated second).")] = 30_000,
    seed: Annotated[int, typer.Option(min=0)] = 0,
    maps: Annotated[int, typer.Option(min=1, help="Training maps: seeds 0..maps-1.")] = 8,
    map_size: Annotated[float, typer.Option(help="Side of the generated maps (m).")] = 15.0,
    episode_seconds: Annotated[float, typer.Option(help="Episode time limit (s).")] = 30.0,
    cost_warmup: Annotated[
        float, typer.Option(help="Fraction of the timesteps over which the cost weight rises from 0 (0: none).")
    ] = 0.0,
    end_penalty: Annotated[
        float, typer.Option(help="Penalty for leaving the arena or rolling over (experiments/rl uses 50).")
    ] = 10.0,
    warm_start: Annotated[
        bool,
        typer.Option(
            help="Clone the scripted go-to-goal controller into the policy before PPO (experiments/rl); with SAC "
            "also fit both critics and pre-fill the replay buffer with the demonstrations."
        ),
    ] = False,
    demo_episodes: Annotated[int, typer.Option(min=1, help="Demonstration episodes of --warm-start.")] = 24,
    gamma: Annotated[float, typer.Option(min=0.0, max=1.0, help="Discount factor (experiments/rl uses 0.995).")] = 0.99,
    n_envs: Annotated[int, typer.Option(min=1, help="Parallel sub-envs (env i seeded seed + i).")] = 1,
    subproc: Annotated[
        bool, typer.Option(help="One process per sub-env (SB3 SubprocVecEnv); the same run as without it.")
    ] = False,
    terrain_obs: Annotated[
        str,
        typer.Option(
            help="What the policy sees of the terrain ahead: 'oracle' (the map's true heights and class ids) or "
            "'sensed' (the range sensor's elevation and its known mask)."
        ),
    ] = "oracle",
    overwrite: Annotated[bool, typer.Option(help="Replace the results of an earlier run in --out.")] = False,
) -> None:
    """Train a PPO (with --cost-limit, PPO-Lagrangian; with --algo sac, SAC) policy on RoughTerrainNav-v0 (progress
    on stdout; CSV and, if installed, TensorBoard logs)."""
    from stability_nav.envs.sensed_obs import TERRAIN_OBS
    from stability_nav.rl.training import ALGOS, TrainConfig, train_policy

    if algo not in ALGOS:
        raise ConfigError(f"--algo must be one of {', '.join(ALGOS)}, got {algo!r}.")
    if algo == "sac" and cost_limit is not None:
        raise ConfigError(
            "--cost-limit trains PPO-Lagrangian, which has no SAC counterpart; pass --cost-weight with "
            "--algo sac, or --algo ppo with --cost-limit."
        )

    if not math.isfinite(cost_weight) or cost_weight < 0:
        raise ConfigError(f"--cost-weight must be finite and >= 0, got {cost_weight!r}.")
    if terrain_obs not in TERRAIN_OBS:
        raise ConfigError(f"--terrain-obs must be one of {', '.join(TERRAIN_OBS)}, got {terrain_obs!r}.")
    lagrangian = _lagrangian(cost_limit, cost_weight, lambda_lr, constraint)
    if sde_sample_freq is not None and not (sde_sample_freq >= 1 or sde_sample_freq == -1):
        raise ConfigError(f"--sde-sample-freq must be -1 or a whole number >= 1, got {sde_sample_freq!r}.")
    if sde_sample_freq is not None and algo != "ppo":
        raise ConfigError("--sde-sample-freq is PPO's state-dependent exploration; drop it with --algo sac.")
    cfg = TrainConfig(
        algo=algo,
        cost_weight=cost_weight,
        lagrangian=lagrangian,
        n_envs=n_envs,
        vec_env="subproc" if subproc else "dummy",
        cost_warmup=cost_warmup,
        timesteps=timesteps,
        seed=seed,
        map_seeds=tuple(range(maps)),
        map_size_m=map_size,
        max_episode_seconds=episode_seconds,
        warm_start=warm_start,
        demo_episodes=demo_episodes,
        gamma=gamma,
        sde_sample_freq=sde_sample_freq,
        env_kwargs={"out_of_arena_penalty": end_penalty, "rollover_penalty": end_penalty, "terrain_obs": terrain_obs},
    )
    path = train_policy(cfg, out)
    print(f"policy: {final_path(path)}")


@writes_output("file")
def evaluate(
    run: Annotated[Path, typer.Argument(help="Run folder written by `stability-nav rl train`.")],
    map_seeds: Annotated[str, typer.Option(help="Held-out map seeds, comma-separated.")] = "1000,1001,1002,1003",
    camera: Annotated[bool, typer.Option(help="Render the label camera and measure the real C3 (slow).")] = False,
    out: Annotated[Optional[Path], typer.Option(help="Write the result as JSON here.")] = None,  # noqa: UP045
    overwrite: Annotated[bool, typer.Option(help="Replace an existing --out file.")] = False,
) -> None:
    """Evaluate a trained policy on held-out maps: success, time to goal, predicted and measured instability."""
    from stability_nav.rl.evaluation import evaluate_policy

    seeds = parse_seeds(map_seeds, "--map-seeds")
    label_fn = None
    if camera:
        from stability_nav.estimator.labels.episodes import episode_c3
        from stability_nav.rl.evaluation import default_c3_max

        c3_max = default_c3_max()
        label_fn = lambda rec: episode_c3(rec, c3_max)  # noqa: E731
    res = evaluate_policy(run, seeds, camera=camera, label_fn=label_fn)
    text = json.dumps(res, indent=2)
    if out is not None:
        out.write_text(text)
    print(json.dumps(res["summary"], indent=2))


app = new_group("Reinforcement learning on RoughTerrainNav-v0 (SB3 PPO, PPO-Lagrangian, SAC).")
add_command(app, "train", train)
add_command(app, "evaluate", evaluate)
