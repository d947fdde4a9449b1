"""Reinforcement learning on RoughTerrainNav-v0: training, the constrained learner, scripted controllers, warm
start and evaluation.

================================  ===================================================================
module                            holds
================================  ===================================================================
``rl.training``                   :class:`TrainConfig`, :func:`train_policy` (SB3 PPO, PPO-Lagrangian or SAC,
                                  logs, curves)
``rl.lagrangian``                 :class:`PPOLagrangian` (a limit on the episode cost), :class:`LagrangianConfig`
``rl.controllers``                :class:`GoalSeeker` (constant speed, the warm start's teacher) and
                                  :class:`TerrainAwareSeeker` (slows by the height patch's roughness)
``rl.front``                      :func:`speed_front`: the constant-speed references' front, a point's fraction
                                  below it
``rl.residual``                   :class:`ResidualSpeed`: a learnt speed fraction over a base controller that steers
                                  (e.g. a planner), :class:`ResidualSpeedPolicy` to run it
``rl.warm_start``                 behaviour cloning of a scripted controller into PPO or SAC (DART
                                  demonstrations; SAC's replay buffer pre-filled with them)
``rl.evaluation``                 :class:`NavPolicy`, :func:`rollout`, :func:`run_episode`, :func:`episode_end`,
                                  :func:`describe_end`, :func:`evaluate_policy`, :func:`evaluate_controller`
``rl.policies``                   the shipped policy (``ppo_rough_terrain_nav.zip`` and its JSON)
================================  ===================================================================

Nothing is imported here, so ``import stability_nav.rl`` stays cheap (SB3 and torch load with training).
"""
