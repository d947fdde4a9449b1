"""PPO with cost_weight 0 against a positive weight and against a cost limit (PPO-Lagrangian) on RoughTerrainNav-v0,
several seeds, held-out evaluation, beside scripted references.

Question: does minimising the *predicted* instability (the shipped estimator's score of the latest 8 x 200
window, the env's ``info["cost"]``) lower the *measured* instability (camera C3 of the frames, physics
stability metrics), what does it cost in time to goal, and does a learnt policy beat driving at a constant speed?

One command reruns everything (resumable: finished runs are skipped)::

    python experiments/rl/run.py                  # train + evaluate every (arm, seed) and reference, the report
    python experiments/rl/run.py --overwrite      # also retrain the runs made with another shipped estimator
    python experiments/rl/run.py --report-only    # rebuild results.json / results.md / front.png / learning_curves.png
    python experiments/rl/run.py --ray auto       # the same runs as tasks on Ray (a cluster or a local instance)
    python experiments/rl/run.py --references-only --eval-maps 1000 --camera-maps 1000 --out /tmp/rl  # a small check
    python experiments/rl/run.py --terrain-obs oracle   # the committed results: policies that see the map's truth

Observation (``--terrain-obs``, :data:`TERRAIN_OBS_DEFAULT`): every arm and reference sees the terrain as a robot
can, ``sensed`` (the env's ``terrain_obs="sensed"``: the range sensor's elevation ahead with its known mask, no
class ids), or as the map knows it, ``oracle`` (the true heights and class ids of the patch ahead, what the
committed results in this folder were made with). Each has its own results folder: ``experiments/rl`` for
``oracle``, ``experiments/rl/sensed`` for ``sensed`` (``--out`` chooses another); every ``eval.json`` and reference
records its observation, and a result made with another is stale like one of another estimator.

Arms (:data:`ARMS`): a cost weight (SB3 PPO on ``reward - weight x cost``) or a cost limit (PPO-Lagrangian,
:mod:`stability_nav.rl.lagrangian`: the mean episode sum of the predicted instability at most the limit, the env's
reward without the cost). Design: every arm starts from the same kind of policy, a behaviour-cloned copy of a
scripted go-to-goal controller (:class:`~stability_nav.rl.controllers.GoalSeeker`, ``TrainConfig.warm_start``), so
the PPO budget goes into learning how the cost changes the driving rather than into learning to reach a goal at all
(from a random initialisation 25 000 steps were not enough: ``results.md``, "Reading these numbers"). The
no-learning references (:data:`REFERENCES`, ``reference.json``) are evaluated the same way: GoalSeeker at five
constant fractions of the top speed, whose points (time to goal, camera C3) make the front a policy has to beat
(:mod:`stability_nav.rl.front`), and the terrain-aware scripted controller
(:class:`~stability_nav.rl.controllers.TerrainAwareSeeker`, slowing by the height patch's roughness ahead).

Per run ``runs/<arm>_s<seed>/`` (``w3.0_s0``, ``limit10.0_s1``): ``policy.zip``, ``config.json``, ``curves.csv`` (one
row per training episode), ``lagrangian.csv`` (cost-limit arms: the multiplier per rollout), ``logs/`` (SB3 CSV;
TensorBoard too where installed) and ``eval.json``: the run folder is the one place a policy is kept (``--ship RUN``
copies one into the package). The (arm, seed) runs and the references are tasks of
:func:`stability_nav.parallel.run_tasks`: ``--workers`` processes here (two at most: the machine has 2 cores), or
Ray tasks with ``--ray auto|ADDRESS`` (the results folder must then be on a file system every node shares); every
task is seeded, so both give the same results. Every ``eval.json`` and reference records the sha256 of the shipped
estimator it was made with (its score is the cost, the predicted instability and the C3 scale); a run made with
another estimator is stale: the command stops and names it, and ``--overwrite`` retrains it (copy the folder
elsewhere first to keep it). A result evaluated on other maps than ``--eval-maps`` / ``--camera-maps`` (its episodes
name their maps) is named the same way; ``--overwrite`` evaluates its policy again, keeping the figures of its
training. The camera films every held-out map by default.

``results.md``'s first line names the world, the estimator and the command; its hand-written section "Reading these
numbers" is kept when the page is rebuilt.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from stability_nav.provenance import pin_warning

HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Arm:
    """One arm: how the cost enters training.

    Attributes:
        prefix: Run folders are ``runs/<prefix>_s<seed>``.
        cost_weight: The env's cost weight (reward minus weight x predicted instability), for SB3's PPO.
        cost_warmup: Fraction of the timesteps over which the weight rises from 0.
        cost_limit: A limit on the mean episode cost instead (PPO-Lagrangian; the weight is then 0).
        constraint: What ``cost_limit`` bounds (``LagrangianConfig.constraint``): ``"episode_sum"`` (the episode's
            summed cost) or ``"step_mean"`` (its mean per step).
        algo: The learner (``TrainConfig.algo``): ``"ppo"`` or ``"sac"`` (SB3 SAC, cost weight only; :data:`SAC`).
        teacher: The warm start's teacher: ``"goal_seeker"`` (the straight line to the goal), ``"planner"``
            (:data:`PLANNER_TEACHER`: the OMPL planner on the map's true classes, its path tracked by pure pursuit,
            :class:`~stability_nav.planners.env_tracking.PlannedPathController`), which goes around the rough band,
            or ``"sensed_planner"`` (:data:`SENSED_PLANNER_TEACHER`: replanning every second on the near-to-far map
            of what the range sensor has sensed,
            :class:`~stability_nav.planners.env_tracking.SensedPlanController`; the sensed observation only), or
            ``"base"`` with ``base``.
        near2far: The observation adds the near-to-far model's predicted instability over the patch (the env's
            ``near2far`` option, :data:`SENSED_PLANNER_TEACHER`'s model; the sensed observation only).
        base: A residual speed policy's base controller (``TrainConfig.base``): ``"sensed_planner"``
            (:data:`SENSED_PLANNER_TEACHER`'s planner steers, the policy's one action sets the fraction of its speed
            command, :mod:`stability_nav.rl.residual`; the warm start clones the planner as it is). None: the
            policy drives the env's actions itself.
        lambda_lr: The multiplier's Adam step (None: :data:`LAMBDA_LR`).
        sde_sample_freq: PPO's state-dependent exploration (``TrainConfig.sde_sample_freq``), None: SB3's default
            noise, drawn anew at every step.
        patch: ``(patch_cells, patch_cell_m)`` of the observation's terrain patch, None: the env's 8 x 0.5 m (4 m
            ahead); the planner's detours need a wider view (:data:`WIDE_PATCH`).
    """

    prefix: str
    cost_weight: float = 0.0
    cost_warmup: float = 0.0
    cost_limit: float | None = None
    constraint: str = "episode_sum"
    algo: str = "ppo"
    teacher: str = "goal_seeker"
    patch: tuple[int, float] | None = None
    near2far: bool = False
    base: str | None = None
    sde_sample_freq: int | None = None
    lambda_lr: float | None = None

    @property
    def label(self) -> str:
        planned = BASE_WORDS[self.base] if self.base is not None else TEACHER_WORDS.get(self.teacher, "")
        planned += NEAR2FAR_WORDS if self.near2far else ""
        planned += SDE_WORDS if self.sde_sample_freq is not None else ""
        if self.algo == "sac":
            return f"SAC, cost_weight {self.cost_weight:g}{planned}"
        if self.cost_limit is not None:
            per_step = " per step" if self.constraint == "step_mean" else ""
            step = f", lambda step {self.lambda_lr:g}" if self.lambda_lr is not None else ""
            return f"cost_limit {self.cost_limit:g}{per_step} (PPO-Lagrangian{step}{planned})"
        warm = f" (warm-up {self.cost_warmup:g})" if self.cost_warmup else ""
        return f"cost_weight {self.cost_weight:g}{warm}" + (f" ({planned[2:]})" if planned else "")


#: Arms: key (as results.json is keyed) -> Arm.
#: Why weight 3 (results.md, "Reading these numbers"): with gamma 0.995 and the scripted controller's held-out
#: episodes under the estimator the weights were chosen on (full speed: 76 steps at predicted 0.118; a third of it:
#: 206 steps at 0.029; standing still: 0.0025), the discounted return of driving at a third of the top speed beats
#: full speed only above weight ~1.7, and at weight 3 standing still is still worse than driving slowly; weight 1
#: (run too, ``--arms 0.0,1.0``) leaves full speed the better choice there. Weight 4.2 is weight 3 in raw C3: the
#: score is C3 / C3_max, and the shipped grid's C3_max (149.6) is 1.42x the 14-run grid's (105.6) that weight 3 was
#: chosen on, so 3 x 1.42 keeps the penalty per unit of camera shake.
#: Why limits 15 and 10: the limit bounds the training episodes of the stochastic policy on the training maps, and
#: with the shipped estimator the warm-started clones' first 20 such episodes summed 16.6-21.1 (about 19; the weight
#: arms' curves.csv, mean cost x steps), the weight-3 and 4.2 runs' last 20 12.5-17.7. Limit 15 asks for what the
#: cost weights reached (a fifth below the start), limit 10 for about half the start (about what the deterministic
#: GoalSeeker's held-out episodes sum to at full speed: 9.1, reference.json's episode_cost).
#: The observation patch of the planner-taught arms: 16 x 16 points 0.75 m apart, 0.4-11.6 m ahead and 5.6 m either
#: side (the 15 m arenas' rough band and the ground around it; the default patch sees 4 m ahead).
WIDE_PATCH = (16, 0.75)
#: The planner teacher's velocity-limit threshold: 0.3, which on the provisional table binds only on dirt_rocks
#: above 1.25 m/s (0.34 at the top speed), so the planner chooses the route and drives it at about full speed
#: (``room.md``: 31-36 % below the front in three runs; lower thresholds turned more and fell back to the front).
PLANNER_TEACHER = {"threshold": 0.3}
#: The sensed planner teacher: the near-to-far model tracked beside this script (the closed loop's, with its card)
#: at threshold 0.2, where ``room.md`` finds it 24 % below the front at about GoalSeeker's full-speed time.
SENSED_PLANNER_TEACHER = {"model": HERE / "near2far" / "near2far.pt", "threshold": 0.2}
#: The residual arms' base: the sensed planner, keeping the rest of its path unless a replan beats it by 5 %. With
#: every replan taking the new path (``switch_margin`` 0, the teacher's), driving at 0.97 of its command instead of 1
#: turned map 1000's episode from 0.045 to 0.185 rad/s of mean |yaw rate| (episode cost 6.4 -> 9.5): the replans'
#: near-equal detours (their objectives within about 2 % of the current path's) flip with where the robot happens to
#: be, so a speed policy over it would learn against that noise; with the margin, 1.0 / 0.97 / 0.9 of the command
#: gave 0.034 / 0.033 / 0.031 rad/s there (at 0.7 one replan still switched: 0.108 rad/s; margins 0.1 and 0.25 kept
#: the first route at every fraction, 0.025 rad/s at 0.7).
RESIDUAL_BASE = {**SENSED_PLANNER_TEACHER, "switch_margin": 0.05}
#: The residual arms' slowest speed fraction, as the page writes it (``TrainConfig.min_fraction``'s default, 1/3).
MIN_FRACTION_TEXT = "a third"
#: What an arm's label adds for its teacher.
TEACHER_WORDS = {"planner": ", planner's clone", "sensed_planner": ", sensed planner's clone"}
#: What an arm's label adds for its base (a residual speed policy).
BASE_WORDS = {"sensed_planner": ", speed over the sensed planner"}
#: The near-to-far model an arm's observation predicts with (``Arm.near2far``), as its ``config.json`` records it:
#: relative to the repository root, where the experiment's commands run.
NEAR2FAR_OBS = (HERE / "near2far" / "near2far.pt").relative_to(HERE.parents[1]).as_posix()
#: What an arm's label adds when its observation carries the near-to-far prediction.
NEAR2FAR_WORDS = ", near-to-far prediction observed"
#: State-dependent exploration's noise weights are drawn once per second of driving (10 steps at 10 Hz): the
#: estimator's window, and longer than the 0.3-0.5 s the robot's speed takes to follow a command, so a perturbed
#: speed lasts long enough to change the cost it is judged by.
SDE_SAMPLE_FREQ = 10
#: What an arm's label adds with state-dependent exploration.
SDE_WORDS = ", state-dependent exploration"
#: The multiplier's Adam step: OmniSafe's 0.035 is sized for hundreds of updates; 20 000 steps are 39 rollouts
#: of 512, and 0.1 lets lambda move by up to about 4 in them.
LAMBDA_LR = 0.1
#: A ten times larger step for the multiplier: at 0.1 it grows by about 0.1 per rollout, to 3-4 in 2 x 10^4 steps,
#: while the policy's std shrinks from 0.37 to about 0.23 (to 0.04 by 10^5 steps, lambda then 15, the residual
#: limit-5 runs' logs); by the time lambda weighs the cost against the standardised reward advantage, too little
#: exploration is left to find where slowing pays. At 1.0 lambda reaches that scale within the first ten rollouts.
LAMBDA_LR_FAST = 1.0
#: The residual arm with a limit on the mean cost per step, about half the warm-started residual's training
#: episodes' 0.16; the arms beside it change one setting each.
RES_STEP = Arm("res_step0.08", cost_limit=0.08, constraint="step_mean", teacher="base", base="sensed_planner")
ARMS = {
    "0.0": Arm("w0.0"),
    "1.0": Arm("w1.0", cost_weight=1.0),
    "3.0": Arm("w3.0", cost_weight=3.0),
    "4.2": Arm("w4.2", cost_weight=4.2),
    "limit15.0": Arm("limit15.0", cost_limit=15.0),
    "limit10.0": Arm("limit10.0", cost_limit=10.0),
    "sac3.0": Arm("sac_w3.0", cost_weight=3.0, algo="sac"),
    "plan0.0": Arm("plan_w0.0", teacher="planner", patch=WIDE_PATCH),
    "planlimit10.0": Arm("plan_limit10.0", cost_limit=10.0, teacher="planner", patch=WIDE_PATCH),
    "splan0.0": Arm("splan_w0.0", teacher="sensed_planner"),
    "splanlimit10.0": Arm("splan_limit10.0", cost_limit=10.0, teacher="sensed_planner"),
    "res0.0": Arm("res_w0.0", teacher="base", base="sensed_planner"),
    "reslimit5.0": Arm("res_limit5.0", cost_limit=5.0, teacher="base", base="sensed_planner"),
    "resn2flimit5.0": Arm("res_n2f_limit5.0", cost_limit=5.0, teacher="base", base="sensed_planner", near2far=True),
    "resstep0.08": RES_STEP,
    "resstep0.08lr1": replace(RES_STEP, prefix="res_step0.08_lr1", lambda_lr=LAMBDA_LR_FAST),
    "ressdestep0.08": replace(RES_STEP, prefix="res_sde_step0.08", sde_sample_freq=SDE_SAMPLE_FREQ),
}
#: The arms one plain command trains (15 runs, about 70 min on 2 cores with ``--terrain-obs oracle``; with the
#: sensed default an estimated 80 min, its env steps running at about 0.8 of the rate); results cover every arm
#: with finished runs.
DEFAULT_ARMS = ("0.0", "3.0", "4.2", "limit15.0", "limit10.0")
SEEDS = (0, 1, 2)
TRAIN_MAPS = tuple(range(32))
EVAL_MAPS = tuple(range(1000, 1006))
#: Every held-out map is a camera map: on three of them the planner-following arms scored well below the front, on
#: all six none did (the sensed page's reading).
CAMERA_MAPS = EVAL_MAPS
MAP_SIZE_M = 15.0
EPISODE_S = 25.0
TIMESTEPS = 20_000
GAMMA = 0.995
LEARNING_RATE = 3e-4
N_STEPS = 512
DEMO_EPISODES = 64
#: SAC arms (``--arms sac3.0``; not among :data:`DEFAULT_ARMS`): TrainConfig's ``sac_*`` settings. The same
#: warm start as PPO's (the actor cloned, both critics fitted to the demonstrations' returns, the demonstrations
#: in the replay buffer, updates from the first step); the entropy coefficient learnt from 0.1 rather than SB3's
#: 1.0, which against rewards of about 0.1 per step would first drive the clone towards uniform actions.
SAC = {
    "sac_buffer_size": 100_000,
    "sac_batch_size": 256,
    "sac_tau": 0.005,
    "sac_train_freq": 1,
    "sac_gradient_steps": 1,
    "sac_ent_coef": "auto_0.1",
    "sac_net_arch": (256, 256),
}
#: Leaving the arena or rolling over must never be cheaper than driving on: 50 is more than the cost an episode
#: collects at weight 1 when it drives to the goal (about 80 steps x 0.2 at full speed).
ENV_KWARGS = {"out_of_arena_penalty": 50.0, "rollover_penalty": 50.0}
#: No-learning references: GoalSeeker at constant fractions of the top speed (``speed_fraction``; the front) and
#: the terrain-aware scripted controller (``controller``).
REFERENCES: dict[str, dict] = {
    "goal_seeker_full_speed": {"speed_fraction": 1.0},
    "goal_seeker_five_sixths_speed": {"speed_fraction": 5.0 / 6.0},
    "goal_seeker_two_thirds_speed": {"speed_fraction": 2.0 / 3.0},
    "goal_seeker_half_speed": {"speed_fraction": 0.5},
    "goal_seeker_third_speed": {"speed_fraction": 1.0 / 3.0},
    "terrain_aware": {"controller": "terrain_aware"},
    "sensed_planner": {"controller": "sensed_planner"},
}
#: References that read the range sensor's map (``terrain_obs="sensed"`` only).
SENSED_REFERENCES = ("sensed_planner",)
PHYSICS_KEYS = (
    "mean_ssm_m",
    "min_ssm_m",
    "mean_fasm_rad",
    "mean_zmp_margin_m",
    "mean_abs_ltr",
    "mean_abs_yaw_rate_radps",
)
#: The observation of a plain command's arms and references (the env's ``terrain_obs``).
TERRAIN_OBS_DEFAULT = "sensed"
#: The observations to choose from, with the words of the results page.
TERRAIN_OBS_WORDS = {
    "sensed": "sensed (range-sensor elevation ahead and its known mask, no class ids)",
    "oracle": "oracle (the true heights and terrain class ids ahead)",
}
#: A result without a recorded observation was made before there was a choice: with the map's truth.
UNRECORDED_TERRAIN_OBS = "oracle"


@dataclass(frozen=True)
class Setup:
    """Where the results go and how large the evaluation is (the defaults are the experiment's).

    Attributes:
        root: The results folder (None: this script's folder, ``experiments/rl``).
        timesteps: PPO env steps per run.
        eval_maps: Held-out maps of the evaluation.
        camera_maps: Held-out maps of the camera C3 evaluation.
        episode_s: Episode time limit (s), in training and evaluation.
        terrain_obs: The env's ``terrain_obs`` of every arm and reference (:data:`TERRAIN_OBS_WORDS`).
        seeds: The training seeds of every arm.
    """

    root: Path | None = None
    timesteps: int = TIMESTEPS
    eval_maps: tuple[int, ...] = EVAL_MAPS
    camera_maps: tuple[int, ...] = CAMERA_MAPS
    episode_s: float = EPISODE_S
    terrain_obs: str = TERRAIN_OBS_DEFAULT
    seeds: tuple[int, ...] = SEEDS

    @property
    def folder(self) -> Path:
        """``root``, else this script's folder for ``oracle`` and its ``sensed/`` for ``sensed``."""
        if self.root is not None:
            return Path(self.root)
        return HERE if self.terrain_obs == "oracle" else HERE / self.terrain_obs


@dataclass(frozen=True)
class Task:
    """One task of the run: ``kind`` ``"train"`` (arm ``name``, ``seed``) or ``"reference"`` (``name``)."""

    kind: str
    name: str
    seed: int | None
    estimator: str
    setup: Setup

    @property
    def label(self) -> str:
        return self.name if self.seed is None else f"{self.name} s{self.seed}"


def _root(root: Path | None) -> Path:
    return HERE if root is None else Path(root)


def run_dir(arm: str, seed: int, root: Path | None = None) -> Path:
    return _root(root) / "runs" / f"{ARMS[arm].prefix}_s{seed}"


def run_dir_named(name: str, root: Path | None = None) -> Path:
    """The run folder ``runs/<name>`` (e.g. ``w4.2_s0``)."""
    return _root(root) / "runs" / name


def reference_path(name: str, root: Path | None = None) -> Path:
    return _root(root) / "references" / f"{name}.json"


def estimator_sha256() -> str:
    """sha256 of the shipped estimator's weights (``stability_nav/estimator/weights/default.pt``)."""
    from stability_nav.estimator.runtime import default_weights_path

    return hashlib.sha256(default_weights_path().read_bytes()).hexdigest()


def made_with(result: Path, sha256: str, terrain_obs: str = TERRAIN_OBS_DEFAULT) -> bool | None:
    """None if ``result`` (an eval.json / reference json) is missing, else whether the estimator ``sha256`` made it
    with the observation ``terrain_obs`` (none recorded: :data:`UNRECORDED_TERRAIN_OBS`)."""
    if not result.is_file():
        return None
    try:
        made = json.loads(result.read_text())
    except (OSError, ValueError):
        return False
    obs = made.get("terrain_obs", UNRECORDED_TERRAIN_OBS)
    return made.get("estimator_sha256") == sha256 and obs == terrain_obs


def result_maps(made: dict) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(held-out maps, camera maps) a result's episodes were driven on, each sorted; empty where it records none."""

    def maps(part: str) -> tuple[int, ...]:
        episodes = (made.get(part) or {}).get("episodes") or []
        return tuple(sorted({int(ep["map_seed"]) for ep in episodes if "map_seed" in ep}))

    return maps("eval"), maps("camera_eval")


def on_maps(made: dict, eval_maps: tuple[int, ...], camera_maps: tuple[int, ...]) -> bool:
    """Whether a result was evaluated on exactly ``eval_maps`` and ``camera_maps`` (in any order)."""
    return result_maps(made) == (tuple(sorted(set(eval_maps))), tuple(sorted(set(camera_maps))))


def reusable_policy(out: Path, sha256: str, terrain_obs: str = TERRAIN_OBS_DEFAULT) -> bool:
    """Whether ``out/policy.zip`` (a run whose evaluation did not finish) was trained with the estimator ``sha256``
    and the observation ``terrain_obs`` (its ``config.json``'s ``env_kwargs``).

    Training writes ``estimator.sha256`` beside the policy; a policy without it, or with another, is trained again.
    """
    marker, config = out / "estimator.sha256", out / "config.json"
    if not ((out / "policy.zip").is_file() and marker.is_file() and marker.read_text().strip() == sha256):
        return False
    try:
        kw = json.loads(config.read_text()).get("env_kwargs", {})
    except (OSError, ValueError, AttributeError):
        return False
    return kw.get("terrain_obs", UNRECORDED_TERRAIN_OBS) == terrain_obs


def train_config(arm: str, seed: int, setup: Setup):
    """The TrainConfig of one (arm, seed)."""
    from stability_nav.rl.training import TrainConfig

    a = ARMS[arm]
    lagrangian = None
    if a.cost_limit is not None:
        from stability_nav.rl.lagrangian import LagrangianConfig

        lr = LAMBDA_LR if a.lambda_lr is None else a.lambda_lr
        lagrangian = LagrangianConfig(cost_limit=a.cost_limit, lambda_lr=lr, constraint=a.constraint)
    sac = SAC if a.algo == "sac" else {}
    patch = {} if a.patch is None else {"patch_cells": a.patch[0], "patch_cell_m": a.patch[1]}
    if a.near2far:
        patch["near2far"] = NEAR2FAR_OBS
    return TrainConfig(
        algo=a.algo,
        cost_weight=a.cost_weight,
        cost_warmup=a.cost_warmup,
        lagrangian=lagrangian,
        timesteps=setup.timesteps,
        seed=seed,
        map_seeds=TRAIN_MAPS,
        map_size_m=MAP_SIZE_M,
        max_episode_seconds=setup.episode_s,
        n_steps=N_STEPS,
        batch_size=64,
        n_epochs=10,
        learning_rate=LEARNING_RATE,
        gamma=GAMMA,
        warm_start=True,
        demo_episodes=DEMO_EPISODES,
        teacher=a.teacher,
        base=a.base,
        sde_sample_freq=a.sde_sample_freq,
        env_kwargs={**ENV_KWARGS, "terrain_obs": setup.terrain_obs, **patch},
        **sac,
    )


def _sensed_planner(settings: dict | None = None):
    """``env -> SensedPlanController`` of ``settings`` (None: :data:`SENSED_PLANNER_TEACHER`; its model loaded
    once)."""
    from functools import partial

    from stability_nav.estimator.near2far.model import load_near2far
    from stability_nav.planners.env_tracking import SensedPlanController

    cfg = dict(SENSED_PLANNER_TEACHER if settings is None else settings)
    return partial(SensedPlanController, model=load_near2far(cfg.pop("model")), **cfg)


def teacher_factory(arm: Arm):
    """``env -> teacher`` of an arm's warm start: None for GoalSeeker and for a residual policy's base (the
    training code builds them), else the planner that tracks its path (:data:`PLANNER_TEACHER`,
    :data:`SENSED_PLANNER_TEACHER`)."""
    if arm.teacher in ("goal_seeker", "base"):
        return None
    if arm.teacher == "sensed_planner":
        return _sensed_planner()
    from functools import partial

    from stability_nav.planners.env_tracking import PlannedPathController

    return partial(PlannedPathController, **PLANNER_TEACHER)


def base_factory(arm: Arm):
    """``env -> controller`` of a residual speed arm's base (:data:`RESIDUAL_BASE`), None for the other arms."""
    return None if arm.base is None else _sensed_planner(RESIDUAL_BASE)


def _c3_label():
    """``label_fn`` of a camera evaluation: an episode's camera C3 / the shipped estimator's C3_max, steering-
    compensated (``measured_c3``, the estimator's label) and the paper's count (``measured_c3_paper``)."""
    from stability_nav.estimator.labels.episodes import episode_c3_by_method
    from stability_nav.rl.evaluation import default_c3_max

    c3_max = default_c3_max()

    def label(rec) -> dict[str, float]:
        c3 = episode_c3_by_method(rec, c3_max, ("compensated", "paper"))
        return {"measured_c3": c3["compensated"], "measured_c3_paper": c3["paper"]}

    return label


def training_record(meta: dict, measured_s: float) -> dict:
    """``train_wall_s`` and ``peak_rss_mb`` of a run's training, as its ``config.json`` (``meta``) records them, so
    that a policy evaluated again (other maps) keeps the figures of its training; a record without them (trained
    before ``config.json`` held its peak memory) falls back to ``measured_s`` and this process's peak."""
    from stability_nav.rl.training import peak_rss_mb

    return {
        "train_wall_s": meta.get("train_wall_s", round(measured_s, 1)),
        "peak_rss_mb": meta.get("peak_rss_mb", peak_rss_mb()),
    }


def train_and_evaluate(arm: str, seed: int, estimator: str, setup: Setup | None = None) -> dict:
    """One (arm, seed): train, evaluate on held-out maps (camera C3 on the camera maps), write eval.json."""
    import torch

    torch.set_num_threads(1)
    from stability_nav.rl.evaluation import evaluate_policy
    from stability_nav.rl.training import peak_rss_mb, train_policy

    setup = Setup() if setup is None else setup
    out = run_dir(arm, seed, setup.folder)
    t0 = time.perf_counter()
    base = base_factory(ARMS[arm])  # its model loaded once, for training and evaluation
    if not reusable_policy(out, estimator, setup.terrain_obs):
        train_policy(train_config(arm, seed, setup), out, teacher_factory(ARMS[arm]), base)
        (out / "estimator.sha256").write_text(estimator + "\n")
    t1 = time.perf_counter()
    plain = evaluate_policy(out, setup.eval_maps, base_factory=base)
    cam = evaluate_policy(out, setup.camera_maps, camera=True, label_fn=_c3_label(), base_factory=base)
    meta = json.loads((out / "config.json").read_text())
    res = {
        "arm": arm,
        **({"weight": arm} if ARMS[arm].cost_limit is None else {"cost_limit": ARMS[arm].cost_limit}),
        "seed": seed,
        "timesteps": setup.timesteps,
        "estimator_sha256": estimator,
        "terrain_obs": setup.terrain_obs,
        **training_record(meta, t1 - t0),
        "eval_wall_s": round(time.perf_counter() - t1, 1),
        "peak_rss_eval_mb": peak_rss_mb(),
        "eval": plain,
        "camera_eval": cam,
    }
    if "lagrangian_multiplier" in meta:
        res["lagrangian_multiplier"] = meta["lagrangian_multiplier"]
    if ARMS[arm].algo != "ppo":
        res["algo"] = ARMS[arm].algo
    (out / "eval.json").write_text(json.dumps(res, indent=2))
    return res


def references_for(terrain_obs: str) -> list[str]:
    """The references a run on ``terrain_obs`` evaluates: all of :data:`REFERENCES` on the sensed observation, those
    that do not read the range sensor's map (:data:`SENSED_REFERENCES`) on the oracle one."""
    return [n for n in REFERENCES if terrain_obs == "sensed" or n not in SENSED_REFERENCES]


def reference_controller(name: str, terrain_obs: str = TERRAIN_OBS_DEFAULT):
    """The controller of a reference: GoalSeeker at its speed fraction, or the terrain-aware controller reading
    the patch of ``terrain_obs``; for the sensed planner, which reads its env, ``env -> controller``
    (:data:`RESIDUAL_BASE`)."""
    from stability_nav.rl.controllers import GoalSeeker, TerrainAwareSeeker

    spec = REFERENCES[name]
    if spec.get("controller") == "sensed_planner":
        return _sensed_planner(RESIDUAL_BASE)
    if spec.get("controller") == "terrain_aware":
        return TerrainAwareSeeker(terrain_obs=terrain_obs)
    return GoalSeeker(speed=spec["speed_fraction"])


def evaluate_reference(name: str, estimator: str, setup: Setup | None = None) -> dict:
    """The scripted controller of ``REFERENCES[name]``, evaluated like a trained policy; writes its JSON."""
    from stability_nav.rl.evaluation import evaluate_controller

    setup = Setup() if setup is None else setup
    t0 = time.perf_counter()
    kw = {**ENV_KWARGS, "map_size_m": MAP_SIZE_M, "max_episode_seconds": setup.episode_s, "cost_weight": 0.0}
    kw["terrain_obs"] = setup.terrain_obs
    spec = dict(REFERENCES[name])
    if spec.get("controller") == "sensed_planner":  # built on each map's env
        ctrl, per_env = None, reference_controller(name, setup.terrain_obs)
        spec["controller_params"] = {k: (v.name if isinstance(v, Path) else v) for k, v in RESIDUAL_BASE.items()}
    else:
        ctrl, per_env = reference_controller(name, setup.terrain_obs), None
        if "controller" in spec:
            spec["controller_params"] = ctrl.params()
    res = {
        "name": name,
        **spec,
        "estimator_sha256": estimator,
        "terrain_obs": setup.terrain_obs,
        "eval": evaluate_controller(ctrl, kw, setup.eval_maps, policy_for_env=per_env),
        "camera_eval": evaluate_controller(
            ctrl, kw, setup.camera_maps, camera=True, label_fn=_c3_label(), policy_for_env=per_env
        ),
    }
    res["eval_wall_s"] = round(time.perf_counter() - t0, 1)
    path = reference_path(name, setup.folder)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=2))
    return res


def run_task(task: Task) -> dict:
    """Run one :class:`Task` (in a worker process or a Ray task)."""
    if task.kind == "reference":
        return evaluate_reference(task.name, task.estimator, task.setup)
    return train_and_evaluate(task.name, task.seed, task.estimator, task.setup)


def _per_seed(evals: list[dict], key: str, camera: bool = False) -> list[float | None]:
    """One value per seed; None (JSON null) where there is none (e.g. time to goal without a success)."""
    part = "camera_eval" if camera else "eval"
    values = [float(e[part]["summary"].get(key, float("nan"))) for e in evals]
    return [round(v, 4) if np.isfinite(v) else None for v in values]


#: The evaluation summaries' keys of results.json and reference.json, with the camera evaluation's under names of
#: their own.
_EVAL_KEYS = (
    "success_rate",
    "time_to_goal_s",
    "predicted_instability",
    "episode_cost",
    *PHYSICS_KEYS,
)
_END_KEYS = ("end_goal", "end_rollover", "end_out_of_arena", "end_time_limit")


def _camera_entries(evals: list[dict]) -> dict:
    return {
        "measured_c3": _per_seed(evals, "measured_c3", camera=True),
        "measured_c3_paper": _per_seed(evals, "measured_c3_paper", camera=True),
        "camera_predicted_instability": _per_seed(evals, "predicted_instability", camera=True),
        "camera_time_to_goal_s": _per_seed(evals, "time_to_goal_s", camera=True),
    }


def _arm_entry(arm: str, evals: list[dict], setup: Setup) -> dict:
    a = ARMS[arm]
    entry = {
        "seeds": [e["seed"] for e in evals],
        "timesteps": setup.timesteps,
        **{k: _per_seed(evals, k) for k in _EVAL_KEYS[:3]},
        **_camera_entries(evals),
        **{k: _per_seed(evals, k) for k in _EVAL_KEYS[3:]},
        "physics_error_rate": _per_seed(evals, "physics_error"),
        **{k: _per_seed(evals, k) for k in _END_KEYS},
        "train_wall_s": [e["train_wall_s"] for e in evals],
        "peak_rss_mb": [e["peak_rss_mb"] for e in evals],
        "eval_maps": list(setup.eval_maps),
        "camera_maps": list(setup.camera_maps),
        "cost_weight": a.cost_weight,
        "cost_warmup": a.cost_warmup,
    }
    if a.cost_limit is not None:
        entry["cost_limit"] = a.cost_limit
        entry["constraint"] = a.constraint
        entry["lagrangian_multiplier"] = [e.get("lagrangian_multiplier") for e in evals]
    if a.algo != "ppo":
        entry["algo"] = a.algo
    return entry


def _reference_entry(r: dict) -> dict:
    entry = {k: _per_seed([r], k) for k in (*_EVAL_KEYS, "physics_error", *_END_KEYS)}
    entry.update(_camera_entries([r]))
    for k in ("speed_fraction", "controller", "controller_params"):
        if k in r:
            entry[k] = r[k]
    return entry


def aggregate(timesteps: int = TIMESTEPS, setup: Setup | None = None) -> dict:
    """results.json (per arm, per-seed lists of every reported quantity, seed order in ``seeds``) and
    reference.json (per reference, one-element lists like a single seed); ``below_front`` in both is the fraction
    by which each (camera time to goal, measured C3) lies below the constant-speed front
    (:func:`constant_speed_front`). Only results made with ``setup.terrain_obs`` count."""
    setup = Setup(timesteps=timesteps) if setup is None else setup
    root = setup.folder
    out = {}
    for arm in ARMS:
        found = (_result_with(run_dir(arm, s, root) / "eval.json", setup) for s in setup.seeds)
        if evals := [e for e in found if e is not None]:
            out[arm] = _arm_entry(arm, evals, setup)
    found = {n: _result_with(reference_path(n, root), setup) for n in REFERENCES}
    refs = {n: _reference_entry(r) for n, r in found.items() if r is not None}
    front = constant_speed_front(refs)
    for entry in (*out.values(), *refs.values()):
        entry["below_front"] = below_front(front, entry)
    (root / "results.json").write_text(json.dumps(out, indent=2))
    (root / "reference.json").write_text(json.dumps(refs, indent=2))
    return out


def _result_with(path: Path, setup: Setup) -> dict | None:
    """The eval.json / reference json at ``path`` if it exists and was made with ``setup.terrain_obs`` on
    ``setup``'s held-out and camera maps, else None (a page never mixes maps or observations)."""
    if not path.is_file():
        return None
    res = json.loads(path.read_text())
    if res.get("terrain_obs", UNRECORDED_TERRAIN_OBS) != setup.terrain_obs:
        return None
    return res if on_maps(res, setup.eval_maps, setup.camera_maps) else None


def has_results(setup: Setup) -> bool:
    """Whether ``setup.folder`` holds a run or reference made with ``setup.terrain_obs`` on ``setup``'s maps."""
    paths = [run_dir(a, s, setup.folder) / "eval.json" for a in ARMS for s in setup.seeds]
    paths += [reference_path(n, setup.folder) for n in REFERENCES]
    return any(_result_with(p, setup) is not None for p in paths)


def constant_speed_front(refs: dict):
    """The front of reference.json's constant-speed references (camera time to goal, measured C3), or None."""
    from stability_nav.errors import ConfigError
    from stability_nav.rl.front import speed_front

    points = [
        (r.get("camera_time_to_goal_s", [None])[0], r["measured_c3"][0]) for r in refs.values() if "speed_fraction" in r
    ]
    if not points:
        return None
    try:
        return speed_front(*zip(*points, strict=True))
    except ConfigError:  # no reference with both values
        return None


def _finite(values: list[float | None]) -> np.ndarray:
    """Per-seed values as floats, None (undefined) as NaN."""
    return np.array([np.nan if v is None else v for v in values], float)


def below_front(front, entry: dict) -> list[float | None]:
    """Per seed, the fraction by which (camera time to goal, measured C3) lies below ``front`` (None: undefined)."""
    if front is None or "camera_time_to_goal_s" not in entry:
        return [None] * len(entry.get("measured_c3", []))
    t, c = _finite(entry["camera_time_to_goal_s"]), _finite(entry["measured_c3"])
    return [round(float(v), 4) if np.isfinite(v) else None for v in np.atleast_1d(front.below(t, c))]


def _fmt(values: list[float | None]) -> str:
    v = _finite(values)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return "n/a"
    return f"{v.mean():.3f} ± {v.std():.3f} (n={v.size})"


def _fmt_single(values: list[float | None]) -> str:
    """A reference's one value (a deterministic controller: no spread over seeds)."""
    v = values[0] if values else None
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.3f}"


def _read_curve(path: Path):
    """The rows of a finished run's CSV (a running job's file may be empty or end mid-row), or None."""
    if not path.is_file() or path.stat().st_size == 0:
        return None
    data = np.atleast_1d(np.genfromtxt(path, delimiter=",", names=True))
    return None if data.size < 2 or data.dtype.names is None else data


#: Line colours of the arms in learning_curves.png.
COLOURS = {
    "0.0": "tab:blue",
    "1.0": "tab:orange",
    "3.0": "tab:red",
    "4.2": "tab:purple",
    "limit15.0": "tab:green",
    "limit10.0": "tab:olive",
    "sac3.0": "tab:brown",
    "plan0.0": "tab:cyan",
    "planlimit10.0": "tab:pink",
    "splan0.0": "tab:gray",
    "splanlimit10.0": "black",
    "res0.0": "gold",
    "reslimit5.0": "tab:red",
    "resn2flimit5.0": "darkred",
    "resstep0.08": "darkgreen",
    "ressdestep0.08": "lime",
    "resstep0.08lr1": "teal",
}


def learning_curves(path: Path, root: Path | None = None, seeds: tuple[int, ...] = SEEDS) -> None:
    """Training curves of the finished runs (moving means); a fourth panel with lambda when a cost-limit run has
    finished; nothing without a finished run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    finished = [(a, s) for a in ARMS for s in seeds if (run_dir(a, s, root) / "eval.json").is_file()]
    if not finished:
        return
    lag = [(a, s) for a, s in finished if (run_dir(a, s, root) / "lagrangian.csv").is_file()]
    fig, axes = plt.subplots(1, 4 if lag else 3, figsize=(18 if lag else 14, 4))
    for arm, seed in finished:
        data = _read_curve(run_dir(arm, seed, root) / "curves.csv")
        if data is None:
            continue
        k = max(1, min(20, data.size // 5))
        smooth = lambda x, k=k: np.convolve(x, np.ones(k) / k, mode="valid")  # noqa: E731
        label = ARMS[arm].label if seed == seeds[0] else None
        for ax, col in zip(axes, ("episode_return", "mean_cost", "success"), strict=False):
            ax.plot(data["timesteps"][k - 1 :], smooth(data[col]), color=COLOURS[arm], alpha=0.7, label=label)
    for arm, seed in lag:
        data = _read_curve(run_dir(arm, seed, root) / "lagrangian.csv")
        if data is not None:
            axes[3].plot(data["timesteps"], data["lambda"], color=COLOURS[arm], alpha=0.7)
    titles = ["episode return", "mean predicted instability", "success rate"]
    for ax, title in zip(axes, titles, strict=False):
        ax.set(xlabel="timesteps", title=f"{title} (moving mean)")
    if lag:
        axes[3].set(xlabel="timesteps", title="Lagrange multiplier lambda (per rollout)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def front_figure(path: Path, results: dict, refs: dict) -> None:
    """Every arm and reference on the (camera time to goal, measured C3) plane: each seed's point, the arm's
    mean with a one-sd bar over seeds on both axes, the scripted references and the constant-speed front between
    them; nothing without a point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arms = [a for a in ARMS if a in results and "camera_time_to_goal_s" in results[a]]
    points = {n: r for n, r in refs.items() if "camera_time_to_goal_s" in r}
    if not arms and not points:
        return
    fig, ax = plt.subplots(figsize=(7.5, 5))
    front = constant_speed_front(refs)
    if front is not None:
        t = np.linspace(min(front.time_s), max(front.time_s), 200)
        ax.plot(t, front.at(t), color="0.5", lw=1.2, label="constant-speed front (GoalSeeker)")
    for name, r in points.items():
        t, c = _finite(r["camera_time_to_goal_s"])[0], _finite(r["measured_c3"])[0]
        aware = "speed_fraction" not in r
        ax.plot(t, c, "D" if aware else "s", color="black" if aware else "0.5", ms=6)
        ax.annotate(
            _ref_label(name).replace(" (no learning)", ""),
            (t, c),
            fontsize=7,
            xytext=(4, 3),
            textcoords="offset points",
        )
    for arm in arms:
        t, c = _finite(results[arm]["camera_time_to_goal_s"]), _finite(results[arm]["measured_c3"])
        ok = np.isfinite(t) & np.isfinite(c)
        if not ok.any():
            continue
        colour = COLOURS.get(arm, "tab:gray")
        ax.plot(t[ok], c[ok], "o", color=colour, alpha=0.35, ms=5)
        ax.errorbar(
            t[ok].mean(),
            c[ok].mean(),
            xerr=t[ok].std(),
            yerr=c[ok].std(),
            fmt="o",
            ms=8,
            capsize=4,
            color=colour,
            label=f"{ARMS[arm].label} (mean ± sd over {int(ok.sum())} seeds)",
        )
    ax.set(
        xlabel="time to goal on the camera maps (s)",
        ylabel="measured C3 / C3_max (camera, compensated)",
        title="Policies against the scripted constant-speed front",
    )
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _camera_episode_pairs(root: Path | None = None, seeds: tuple[int, ...] = SEEDS) -> list[tuple[float, float]]:
    """(predicted instability, measured C3) of every finished camera episode, runs and references."""
    files = [run_dir(a, s, root) / "eval.json" for a in ARMS for s in seeds]
    files += [reference_path(n, root) for n in REFERENCES]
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
    spec = REFERENCES[name]
    if spec.get("controller") == "terrain_aware":
        return "terrain-aware scripted controller (no learning)"
    if spec.get("controller") == "sensed_planner":
        return "sensed planner, the residual arms' base (no learning)"
    return f"GoalSeeker at {spec['speed_fraction']:.2g} x top speed (no learning)"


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


#: The table of results.md: (row label, key of results.json / reference.json).
REPORT_ROWS = (
    ("success rate (held-out maps)", "success_rate"),
    ("time to goal (s, successful episodes)", "time_to_goal_s"),
    ("mean predicted instability", "predicted_instability"),
    ("episode cost (sum of the predicted instability per episode)", "episode_cost"),
    ("measured C3 / C3_max (camera maps, steering-compensated)", "measured_c3"),
    ("measured C3 / C3_max (camera maps, the paper's count)", "measured_c3_paper"),
    ("time to goal on the camera maps (s)", "camera_time_to_goal_s"),
    ("measured C3 below the constant-speed front (fraction)", "below_front"),
    ("predicted instability, same camera episode", "camera_predicted_instability"),
    ("mean static stability margin (m)", "mean_ssm_m"),
    ("min static stability margin (m)", "min_ssm_m"),
    ("mean force-angle margin (rad)", "mean_fasm_rad"),
    ("mean ZMP margin (m)", "mean_zmp_margin_m"),
    ("mean abs(LTR)", "mean_abs_ltr"),
    ("mean abs(yaw rate) (rad/s)", "mean_abs_yaw_rate_radps"),
    ("physics errors per episode", "physics_error_rate"),
    ("episodes ending: rollover", "end_rollover"),
    ("episodes ending: left the arena", "end_out_of_arena"),
    ("episodes ending: time limit", "end_time_limit"),
    ("final Lagrange multiplier", "lagrangian_multiplier"),
    ("training wall time (s)", "train_wall_s"),
    ("peak RSS of the run's process (MB)", "peak_rss_mb"),
)


def _sac_text(setup: Setup) -> str:
    """What the SAC arms were trained with (the page's setup text, when one is in the table)."""
    return (
        f" SAC arms: SB3 SAC (MlpPolicy {'x'.join(map(str, SAC['sac_net_arch']))} actor and two such critics, "
        f"replay buffer {SAC['sac_buffer_size']}, batch {SAC['sac_batch_size']}, tau {SAC['sac_tau']:g}, "
        f"{SAC['sac_gradient_steps']} gradient step per env step, lr {LEARNING_RATE:g}, gamma {GAMMA:g}, entropy "
        f"coefficient learnt from {SAC['sac_ent_coef'].removeprefix('auto_')} towards the target entropy -2, "
        "VecNormalize on observations only) on the arm's weighted reward, warm-started from the same "
        f"{DEMO_EPISODES} GoalSeeker demonstration episodes (the actor's squashed mean cloned, both critics fitted to "
        "the returns of the executed noisy actions, the demonstrations pre-filling the replay buffer; updates from the "
        f"first step), then **{setup.timesteps} SAC env steps per run**."
    )


def _setup_text(setup: Setup, arms: tuple[str, ...] = ()) -> str:
    sac = _sac_text(setup) if any(ARMS[a].algo == "sac" for a in arms) else ""
    if any(ARMS[a].teacher == "planner" for a in arms):
        cells, spacing = WIDE_PATCH
        sac += (
            ' Planner-taught arms ("planner\'s clone"): the warm start clones the OMPL planner instead of GoalSeeker '
            f"(BIT* on each training map's true classes and the provisional table, threshold "
            f"{PLANNER_TEACHER['threshold']:g}, its path tracked by pure pursuit from the simulator's pose: "
            "`stability_nav.planners.env_tracking.PlannedPathController`), which leaves the straight line around the "
            f"rough band where that pays; their observation patch is {cells} x {cells} points {spacing:g} m apart "
            f"({spacing / 2:.2f}-{(cells - 0.5) * spacing:.1f} m ahead, {(cells / 2 - 0.5) * spacing:.1f} m either "
            "side) instead of 8 x 8 at 0.5 m, so that the band and the ground around it are in view."
        )
    if any(ARMS[a].teacher == "sensed_planner" for a in arms):
        sac += (
            ' Sensed-planner-taught arms ("sensed planner\'s clone"): the warm start clones '
            "`stability_nav.planners.env_tracking.SensedPlanController` (a replan every second, Dijkstra on the "
            "near-to-far map of the elevation the range sensor has sensed so far, unsensed ground at the model's "
            f"prior, threshold {SENSED_PLANNER_TEACHER['threshold']:g}; the model `near2far/near2far.pt` beside this "
            "page's script), which sees no more of the ground than the policy's sensor does; the default patch."
        )
    if any(ARMS[a].base is not None for a in arms):
        sac += (
            ' Residual arms ("speed over the sensed planner"): the same sensed planner steers (its path and yaw-rate '
            "command), and the policy's one action in [-1, 1] sets the fraction of the planner's command it drives at, "
            f"{MIN_FRACTION_TEXT} to 1 (speed and yaw rate scaled together, so the path keeps its curvature; "
            "`stability_nav.rl.residual`); the policy also observes the planner's command. The warm start clones the "
            "planner as it is (fraction 1)."
        )
    if any(ARMS[a].near2far for a in arms):
        sac += (
            ' Arms with "near-to-far prediction observed": the observation also carries the near-to-far model\'s '
            f"predicted instability over the patch (the env's `near2far` option, `{NEAR2FAR_OBS}`)."
        )
    if any(ARMS[a].sde_sample_freq is not None for a in arms):
        sac += (
            ' Arms with "state-dependent exploration": PPO explores with gSDE (SB3\'s `use_sde`), the action noise a '
            f"linear function of the actor's last hidden layer whose weights are drawn anew every {SDE_SAMPLE_FREQ} "
            "steps (1 s), scaled after the warm start to the same std over the demonstrations."
        )
    return (
        "SB3 PPO (MlpPolicy 64x64, n_steps 512, batch 64, 10 epochs, lr "
        f"{LEARNING_RATE:g}, gamma {GAMMA:g}, VecNormalize on observations), warm-started by behaviour cloning of "
        f"the scripted GoalSeeker ({DEMO_EPISODES} noisy demonstration episodes per run on the training maps; actor, "
        f"critic at the arm's weight and observation statistics), then **{setup.timesteps} PPO env steps per run** "
        f"({setup.timesteps / 10:.0f} s of simulated driving), seeds {list(setup.seeds)}; training maps: generated "
        f"{MAP_SIZE_M:g} m x {MAP_SIZE_M:g} m arenas with seeds {TRAIN_MAPS[0]}..{TRAIN_MAPS[-1]} (one per "
        f"episode), {setup.episode_s:g} s episodes; the observation's terrain part (arms and references): "
        f"{TERRAIN_OBS_WORDS[setup.terrain_obs]}. Cost-limit arms: PPO-Lagrangian on the same PPO (a cost critic, "
        f"the advantage (A_r - lambda A_c) / (1 + lambda), lambda from 0.001 by one Adam step of {LAMBDA_LR:g} per "
        'rollout on the mean episode cost minus the limit; the cost critic is warm-started too; a limit "per '
        "step\" bounds each episode's mean cost per step instead of its sum, the cost critic seeing each step's cost "
        "minus the limit). Evaluation: "
        f"deterministic policy, one episode on each held-out map {list(setup.eval_maps)}; leaving the arena and "
        f"rolling over cost {ENV_KWARGS['out_of_arena_penalty']:g}; camera C3 from the 60 Hz label camera (640x480, "
        f"2 m ArUco board 3 m behind the goal) on maps {list(setup.camera_maps)}, window C3 divided by the shipped "
        "estimator's C3_max, steering-compensated (the estimator's label; the front and the fraction below it use "
        "it) and, beside it, the paper's count. Every arm computes the cost with the shipped estimator; weight 0 only "
        "leaves it out of the reward. The reference columns are scripted controllers (no learning), evaluated on the "
        "same maps; the constant-speed front joins the GoalSeeker references no other beats in both camera time to "
        "goal and measured C3, and a point's fraction below it is (front C3 - its C3) / front C3 at its own time "
        f"(`stability_nav.rl.front`). Values: mean ± std over seeds (n = seeds with a finite value).{sac}"
    )


def _front_text(front) -> list[str]:
    if front is None:
        return []
    corners = ", ".join(f"({t:.1f} s, {c:.3f})" for t, c in zip(front.time_s, front.c3, strict=True))
    line = f"Constant-speed front (camera time to goal, measured C3 / C3_max): {corners}."
    if len(front.time_s) < 5:
        line += (
            f" Only {len(front.time_s)} constant-speed references are recorded here: the front joins them by straight "
            "lines; on a held-out map driven at five speeds (1, 5/6, 2/3, 1/2, 1/3) the intermediate speeds lay below "
            "such lines, so these fractions overstate how far a point lies below a front of five or more speeds."
        )
    return ["", line]


def _table(results: dict, refs: dict) -> list[str]:
    arms, ref_names = [a for a in ARMS if a in results], [n for n in REFERENCES if n in refs]
    front = constant_speed_front(refs)
    results, refs = ({k: dict(v) for k, v in d.items()} for d in (results, refs))
    for entry in (*results.values(), *refs.values()):
        entry.setdefault("below_front", below_front(front, entry))
        entry.setdefault("physics_error_rate", entry.get("physics_error"))
    lines = [
        "| quantity | " + " | ".join([ARMS[a].label for a in arms] + [_ref_label(n) for n in ref_names]) + " |",
        "|---|" + "---|" * (len(arms) + len(ref_names)),
    ]
    for label, key in REPORT_ROWS:
        cells = [_fmt(results[a][key]) if key in results[a] else "" for a in arms]
        cells += [_fmt_single(refs[n][key]) if key in refs[n] else "" for n in ref_names]
        if any(cells):
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines + _front_text(front)


def report(results: dict, timesteps: int, command: str | None = None, setup: Setup | None = None) -> None:
    setup = Setup(timesteps=timesteps) if setup is None else setup
    root = setup.folder
    arms = [a for a in ARMS if a in results]
    ref_file = root / "reference.json"
    refs = json.loads(ref_file.read_text()) if ref_file.is_file() else {}
    if not arms and not refs:
        return
    learner = "PPO and SAC" if any(ARMS[a].algo == "sac" for a in arms) else "PPO"
    what = (
        f"{learner} on RoughTerrainNav-v0: {' vs '.join(ARMS[a].label for a in arms)}"
        if arms
        else "Scripted references"
    )
    lines = [
        f"# {what} — world: {world_text()}; observation: {setup.terrain_obs}; "
        f"estimator: the shipped default (`estimator/weights/default.pt`, sha256 {estimator_sha256()[:12]}); "
        f"command: `{command or 'python experiments/rl/run.py'}`",
        "",
        _setup_text(setup, tuple(arms)),
        "",
        *_table(results, refs),
    ]
    pairs = [
        (p, c)
        for a in arms
        for p, c in zip(results[a]["camera_predicted_instability"], results[a]["measured_c3"], strict=True)
        if p is not None and c is not None
    ]
    lines += _correlation(pairs, f"Across the {len(pairs)} policies' camera episodes (every arm and seed), per policy")
    ep_pairs = _camera_episode_pairs(root, setup.seeds)
    lines += _correlation(
        ep_pairs,
        f"Per camera episode ({len(ep_pairs)} episodes: every policy and reference on maps {list(setup.camera_maps)})",
    )
    if (root / "front.png").is_file():
        lines += ["", "![time to goal against measured C3](front.png)"]
    lines += ["", "![learning curves](learning_curves.png)", ""] if (root / "learning_curves.png").is_file() else [""]
    if (reading := kept_reading(root / "results.md")) is not None:
        lines += [reading]
    (root / "results.md").write_text("\n".join(lines))
    print("\n".join(lines))


def ship(run_name: str, root: Path | None = None) -> Path:
    """Copy ``<root>/runs/<run_name>/policy.zip`` (root: this script's folder) to the package's demo policy, with its
    config, source and sha256."""
    src = run_dir_named(run_name, root)
    cfg = json.loads((src / "config.json").read_text())
    dest = HERE.parents[1] / "rl" / "policies"
    data = (src / "policy.zip").read_bytes()
    how = (
        f"cost weight {cfg['cost_weight']:g} (reward minus {cfg['cost_weight']:g} x the shipped estimator's predicted "
        "instability)"
        if not cfg.get("lagrangian")
        else f"PPO-Lagrangian, cost limit {cfg['lagrangian']['cost_limit']:g} on the "
        f"{'mean per step' if cfg['lagrangian'].get('constraint') == 'step_mean' else 'mean episode sum'} of the "
        "shipped estimator's predicted instability"
    )
    terrain = cfg.get("env_kwargs", {}).get("terrain_obs", UNRECORDED_TERRAIN_OBS)
    source = _shown_path(src / "policy.zip")
    algo = cfg.get("algo", "ppo")
    learner = "PPO (MlpPolicy 64x64)" if algo == "ppo" else "SAC (MlpPolicy)"
    meta = {
        "description": (
            f"SB3 {learner} on stability_nav/RoughTerrainNav-v0 with {how}, warm-started from the "
            f"behaviour-cloned GoalSeeker, {cfg['timesteps']} {algo.upper()} steps, observation {terrain}; copied from "
            f"{source} (python experiments/rl/run.py --terrain-obs {terrain} --ship {run_name})."
        ),
        "source": source,
        "sha256": hashlib.sha256(data).hexdigest(),
        **cfg,
    }
    (dest / "ppo_rough_terrain_nav.zip").write_bytes(data)
    (dest / "ppo_rough_terrain_nav.json").write_text(json.dumps(meta, indent=2))
    return dest / "ppo_rough_terrain_nav.zip"


def _shown_path(path: Path) -> str:
    """``path`` relative to the repository when it lies inside it, else as it is."""
    try:
        return path.resolve().relative_to(HERE.parents[1]).as_posix()
    except ValueError:
        return str(path)


def _stale_message(stale, other, root: Path, sha: str, terrain_obs: str, maps) -> str:
    """The one line naming results of another estimator or observation (``stale``) or other maps (``other``)."""

    def listed(paths) -> str:
        return ", ".join(p.relative_to(root).as_posix() for p in paths)

    def seeds(values) -> str:
        return ",".join(map(str, values))

    problems, fixes = [], []
    if stale:
        problems.append(
            f"{listed(stale)} made with another estimator than the shipped one (sha256 {sha[:12]}) or another "
            f"observation than --terrain-obs {terrain_obs}"
        )
        fixes.append("retrain those (archive them first to keep them)")
    if other:
        problems.append(
            f"{listed(other)} evaluated on other maps than --eval-maps {seeds(maps[0])} --camera-maps {seeds(maps[1])}"
        )
        fixes.append("evaluate those again (their policies are kept)")
    return (
        f"ERROR: {'; '.join(problems)}; pass --overwrite to {' and '.join(fixes)}, or another --out, --terrain-obs, "
        "the maps they were made with, or --report-only."
    )


def pending(
    arms: list[str],
    overwrite: bool,
    root: Path | None = None,
    references: bool = True,
    terrain_obs: str = TERRAIN_OBS_DEFAULT,
    seeds: tuple[int, ...] = SEEDS,
    maps: tuple[tuple[int, ...], tuple[int, ...]] = (EVAL_MAPS, CAMERA_MAPS),
) -> tuple[list[tuple[str, int]], list[str], str]:
    """(arm, seed) runs and references still to make with the shipped estimator and ``terrain_obs`` on ``maps``
    (held-out maps, camera maps), and the estimator's sha256.

    Results made with another estimator or another observation are stale: a one-line error names them, or with
    ``overwrite`` they are removed here and made again. Results evaluated on other maps are named the same way;
    ``overwrite`` removes only their evaluation, so their policies are evaluated again, not retrained.
    ``references=False`` leaves the references out.
    """
    root = _root(root)
    sha = estimator_sha256()
    results = {run_dir(a, s, root): run_dir(a, s, root) / "eval.json" for s in seeds for a in arms}
    names = references_for(terrain_obs) if references else []
    results.update({(p := reference_path(n, root)): p for n in names})
    state = {key: made_with(path, sha, terrain_obs) for key, path in results.items()}
    stale = [p for p, ok in state.items() if ok is False]
    other = [p for p, ok in state.items() if ok and not on_maps(json.loads(results[p].read_text()), *maps)]
    if (stale or other) and not overwrite:
        sys.exit(_stale_message(stale, other, root, sha, terrain_obs, maps))
    for p in stale:
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    for p in other:
        results[p].unlink()
        state[p] = None
    jobs = [(a, s) for s in seeds for a in arms if not state[run_dir(a, s, root)]]
    refs = [n for n in names if not state[reference_path(n, root)]]
    return jobs, refs, sha


def command_line(a: argparse.Namespace) -> str:
    """The command of the results page: ``python experiments/rl/run.py`` and the options off their defaults."""
    shown = f" --timesteps {a.timesteps}" if a.timesteps != TIMESTEPS else ""
    shown += f" --arms {a.arms}" if a.arms != ",".join(DEFAULT_ARMS) else ""
    shown += f" --workers {a.workers}" if a.workers != 2 else ""
    for option, default in (("seeds", SEEDS), ("eval_maps", EVAL_MAPS), ("camera_maps", CAMERA_MAPS)):
        value = getattr(a, option, default)
        if tuple(value) != default:
            shown += f" --{option.replace('_', '-')} {','.join(map(str, value))}"
    if getattr(a, "episode_seconds", EPISODE_S) != EPISODE_S:
        shown += f" --episode-seconds {a.episode_seconds:g}"
    if getattr(a, "terrain_obs", TERRAIN_OBS_DEFAULT) != TERRAIN_OBS_DEFAULT:
        shown += f" --terrain-obs {a.terrain_obs}"
    return "python experiments/rl/run.py" + shown + (" --references-only" if getattr(a, "references_only", 0) else "")


def _seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"comma-separated seeds, got {text!r}") from err
    if not seeds:
        raise argparse.ArgumentTypeError("at least one seed")
    return seeds


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=TIMESTEPS, help="PPO env steps per run (~8 min on one core).")
    ap.add_argument("--workers", type=int, default=2, choices=(1, 2), help="Worker processes (without --ray).")
    ap.add_argument("--ray", metavar="auto|ADDRESS", help="Run the tasks on Ray ('auto': RAY_ADDRESS or local).")
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--references-only", action="store_true", help="Evaluate the references only (no training).")
    ap.add_argument("--arms", default=",".join(DEFAULT_ARMS), help=f"Arms to train, of {list(ARMS)}.")
    ap.add_argument("--seeds", type=_seeds, default=SEEDS, help="Training seeds of every arm (comma-separated).")
    ap.add_argument("--eval-maps", type=_seeds, default=EVAL_MAPS, help="Held-out maps (comma-separated seeds).")
    ap.add_argument("--camera-maps", type=_seeds, default=CAMERA_MAPS, help="Held-out maps of the camera C3.")
    ap.add_argument("--episode-seconds", type=float, default=EPISODE_S, help="Episode time limit (s).")
    ap.add_argument(
        "--terrain-obs",
        choices=tuple(TERRAIN_OBS_WORDS),
        default=TERRAIN_OBS_DEFAULT,
        help="What the arms and references see of the terrain ahead: 'sensed' (range sensor) or 'oracle' (the map's "
        "true heights and class ids; the committed results). Default results folder: experiments/rl/sensed or "
        "experiments/rl.",
    )
    ap.add_argument("--out", type=Path, default=None, help="Results folder (default: experiments/rl).")
    ap.add_argument(
        "--overwrite", action="store_true", help="retrain the runs made with another estimator (stale ones)"
    )
    ap.add_argument("--ship", metavar="RUN", help="Ship runs/RUN/policy.zip as the package's demo policy and exit.")
    a = ap.parse_args(argv)
    a.arm_list = [w.strip() for w in a.arms.split(",") if w.strip()]
    if unknown := [w for w in a.arm_list if w not in ARMS]:
        ap.error(f"--arms: unknown arm(s) {unknown}; choose from {list(ARMS)}")
    if not (math.isfinite(a.episode_seconds) and a.episode_seconds > 0):
        ap.error(f"--episode-seconds must be finite and > 0, got {a.episode_seconds!r}")
    uses_planner = [w for w in a.arm_list if "sensed_planner" in (ARMS[w].teacher, ARMS[w].base) or ARMS[w].near2far]
    if a.terrain_obs != "sensed" and (sensed := uses_planner):
        ap.error(
            f"--arms {','.join(sensed)}: the sensed planner plans on the range sensor's map; use --terrain-obs sensed"
        )
    return a


def _refresh(setup: Setup, command: str) -> None:
    """results.json, reference.json, the curves and results.md from what has finished."""
    results = aggregate(setup.timesteps, setup)
    learning_curves(setup.folder / "learning_curves.png", setup.folder, setup.seeds)
    ref_file = setup.folder / "reference.json"
    front_figure(setup.folder / "front.png", results, json.loads(ref_file.read_text()) if ref_file.is_file() else {})
    report(results, setup.timesteps, command, setup)


def run_all(tasks: list[Task], workers: int, cluster: str | None, command: str) -> None:
    """Run the tasks (references first: they are short), refreshing the report as each finishes."""
    from stability_nav.parallel import run_tasks

    def finished(result) -> None:
        if result.ok:
            print(f"done {result.label}: {result.value['eval']['summary']}", flush=True)
        else:
            print(f"FAILED {result.label}: {result.error!r}", file=sys.stderr, flush=True)
        try:  # a partial report must never stop the remaining runs
            _refresh(result.task.setup, command)
        except Exception as err:
            print(f"partial report failed: {err!r}", file=sys.stderr, flush=True)

    run_tasks(
        run_task,
        tasks,
        jobs=workers,
        cluster=cluster,
        desc="rl",
        unit="task",
        label=lambda t: t.label,
        catch=(Exception,),  # one failed run must not lose the others
        on_result=finished,
    )


def main(argv: list[str] | None = None) -> None:
    a = parse_args(argv)
    setup = Setup(
        a.out, a.timesteps, tuple(a.eval_maps), tuple(a.camera_maps), a.episode_seconds, a.terrain_obs, tuple(a.seeds)
    )
    command = command_line(a)
    if not a.report_only and (warning := pin_warning(HERE.parents[1] / "constraints.txt")):
        print(warning, file=sys.stderr)
    if a.ship:
        if not (run := run_dir_named(a.ship, setup.folder) / "policy.zip").is_file():
            sys.exit(f"ERROR: {run} not found; pass a run of {setup.folder / 'runs'} (--terrain-obs, --out choose it).")
        print(f"shipped: {ship(a.ship, setup.folder)}")
        return
    if a.report_only and not has_results(setup):
        sys.exit(
            f"ERROR: {setup.folder} holds no results made with --terrain-obs {setup.terrain_obs} on --eval-maps "
            f"{','.join(map(str, setup.eval_maps))} --camera-maps {','.join(map(str, setup.camera_maps))}; run "
            "without --report-only first, or pass the --terrain-obs, maps (and --out) the results were made with."
        )
    if not a.report_only:
        from stability_nav.errors import ConfigError
        from stability_nav.parallel import check_cluster

        try:
            check_cluster(a.ray)
        except ConfigError as err:
            sys.exit(f"ERROR: {err}")
        setup.folder.mkdir(parents=True, exist_ok=True)
        arms = [] if a.references_only else a.arm_list
        jobs, refs, sha = pending(
            arms,
            a.overwrite,
            setup.folder,
            terrain_obs=setup.terrain_obs,
            seeds=setup.seeds,
            maps=(setup.eval_maps, setup.camera_maps),
        )
        tasks = [Task("reference", n, None, sha, setup) for n in refs]
        tasks += [Task("train", arm, s, sha, setup) for arm, s in jobs]
        run_all(tasks, a.workers, a.ray, command)
    _refresh(setup, command)


if __name__ == "__main__":
    main()
