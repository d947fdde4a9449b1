"""Why an episode ended and the policy rollout (rl/evaluation.py), on synthetic infos and a scripted stand-in env."""

from __future__ import annotations

import numpy as np
import pytest

from stability_nav.rl.evaluation import END_WORDS, describe_end, episode_end, rollout


def _info(**kw) -> dict:
    base = {"is_success": False, "reward_rollover": 0.0, "reward_out_of_arena": 0.0, "physics_error": ""}
    return {**base, **kw}


@pytest.mark.parametrize(
    ("info", "terminated", "end", "words"),
    [
        (_info(is_success=True), True, "goal", "reached the goal"),
        (_info(reward_rollover=-10.0), True, "rollover", "rolled over"),
        (_info(reward_out_of_arena=-10.0), True, "out_of_arena", "left the arena"),
        (_info(physics_error="mjWARN_BADQACC"), False, "physics_error", "physics error (mjWARN_BADQACC)"),
        (_info(), False, "time_limit", "time limit"),
        (_info(), True, "terminated", "terminated"),
    ],
)
def test_episode_end_gives_one_reason_and_its_words(info, terminated, end, words):
    assert episode_end(info, terminated) == end
    assert end in END_WORDS
    assert describe_end(info, terminated) == words


class _LineEnv:
    """Stand-in for RoughTerrainNav-v0: x advances by the action; the goal is at x = 1; costs valid from step 2."""

    def reset(self, *, seed=None):
        self.x, self.n, self.seed = 0.0, 0, seed
        return np.array([self.x]), {}

    def step(self, action):
        self.x += float(action[0])
        self.n += 1
        reached = self.x >= 1.0 - 1e-9
        info = _info(is_success=reached, cost=0.1 * self.n, cost_valid=self.n >= 2, x_position=self.x)
        return np.array([self.x]), 0.0, reached, False, info


class _Step:
    def predict(self, obs, deterministic=True):
        assert deterministic
        return np.array([0.25]), None


def test_rollout_steps_to_the_end_collects_valid_costs_and_calls_back_each_step():
    env, seen = _LineEnv(), []
    ro = rollout(env, _Step(), seed=7, on_step=lambda info: seen.append(info["x_position"]))
    assert env.seed == 7 and ro.steps == 4 and ro.terminated and ro.end == "goal"
    np.testing.assert_allclose(seen, [0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(ro.costs, [0.2, 0.3, 0.4])
    assert ro.info["is_success"]
