"""Planning on the RND bonus alone until the reward is first fitted (``train.explore_before_fit``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from moprl import keys
from moprl.planning import CEMPlanner
from moprl.testing import make_toy_model_env
from moprl_recipes import factories as F
from moprl_recipes.run_identity import config_hash

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_mop_rl import _cfg, _run  # noqa: E402


def _step_reward(env, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    td = TensorDict({keys.OBS: obs, keys.ACTION: action}, batch_size=[obs.shape[0]])
    out = env.step(td)
    return out.get(keys.NEXT_REWARD).squeeze(-1), out.get(keys.NEXT_OBS)


def test_reward_weight_scales_the_learned_reward_and_keeps_the_bonus():
    env = make_toy_model_env(goal=(1.0, 0.0), rnd_weight=0.5)
    obs, action = torch.tensor([[0.2, -0.3], [0.0, 0.5]]), torch.tensor([[1.0, 0.0], [-1.0, 1.0]])
    full, nxt = _step_reward(env, obs, action)
    learned = env.reward.members(nxt).mean(-1)
    torch.testing.assert_close(full, learned + 0.5 * nxt.norm(dim=-1))
    env.reward_weight = 0.0
    bonus_only, nxt0 = _step_reward(env, obs, action)
    torch.testing.assert_close(nxt0, nxt)
    torch.testing.assert_close(bonus_only, 0.5 * nxt.norm(dim=-1))
    with pytest.raises(ValueError, match="reward_weight must be >= 0"):
        env.reward_weight = -1.0
    env.reward_weight = 1.0
    with env.planning_weights(reward=0.0):  # the block plans on the bonus alone, then the weight comes back
        torch.testing.assert_close(_step_reward(env, obs, action)[0], bonus_only)
    assert env.reward_weight == 1.0
    with env.planning_weights(rnd=0.0):  # an evaluation's objective: the learned reward alone
        torch.testing.assert_close(_step_reward(env, obs, action)[0], learned)
    assert (env.reward_weight, env.rnd_weight) == (1.0, 0.5)


def test_a_plan_on_the_bonus_alone_leaves_the_goal_the_reward_holds_it_at():
    # the reward's goal is the start; the bonus (the state's norm) grows away from it
    start = TensorDict({keys.OBS: torch.zeros(1, 2)}, batch_size=[1])

    def reached(reward_weight: float) -> float:
        env = make_toy_model_env(goal=(0.0, 0.0), rnd_weight=0.05)
        env.reward_weight = reward_weight
        planner = CEMPlanner(env, 6, 4, 64, 8, generator=torch.Generator().manual_seed(0))
        obs = start.get(keys.OBS)
        for _ in range(6):  # act in the model env: the first planned action each step
            action = planner.planning(TensorDict({keys.OBS: obs}, batch_size=[1]))
            _, obs = _step_reward(env, obs, action)
        return float(obs.norm())

    assert reached(1.0) < 0.2
    assert reached(0.0) > 0.8


def test_the_first_episode_plans_on_the_bonus_and_the_next_on_the_fitted_reward(tmp_path):
    base = config_hash(_cfg(tmp_path))
    # a tiny bonus weight: planned on the bonus alone, the recorded planning reward is tiny too
    cfg = _cfg(tmp_path / "explore", "train.explore_before_fit=true", "reward.rnd.weight=1e-6")
    assert config_hash(cfg) != base
    res = _run(cfg)
    assert res["num_queries"] == 5
    pairs = F.make_dataset(tmp_path / "explore", 5).as_tensordict()
    episode = pairs.get(keys.QUERY_ID)[:, 0]
    planned, members = pairs.get(keys.REWARD_HAT), pairs.get(keys.REWARD_MEMBERS)
    first, later = episode == episode.min(), episode > episode.min()
    assert first.any() and later.any()
    assert planned[first].abs().max() < 1e-4  # the bonus alone (the learned reward's weight 0)
    assert members[first].abs().max() > 1e-3  # ... though the (untrained) reward was not zero there
    # from the second episode on: the reward ensemble's mean (plus the negligible bonus)
    torch.testing.assert_close(planned[later], members[later].mean(-1), atol=1e-4, rtol=0)


@pytest.mark.parametrize("override, message", [
    ("train.explore_before_fit=yes", "train.explore_before_fit"),
    ("train.explore_before_fit=true reward.rnd.weight=0", "set reward.rnd.weight > 0"),
    ("train.explore_before_fit=true collector=multiprocess", "needs collector=single"),
])
def test_bad_explore_before_fit_settings_fail_up_front(tmp_path, override, message):
    with pytest.raises(F.ConfigError, match=message):
        F.validate_mop_rl(_cfg(tmp_path, *override.split()))
