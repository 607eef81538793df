"""ItchScratchEnv: specs, seeding, options, the ground-truth reward and a reaching controller."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torchrl.envs import SerialEnv
from torchrl.envs.utils import RandomPolicy, check_env_specs

from moprl import keys
from moprl.envs import ItchReachController, ItchScratchEnv, itch_reward, itch_scratching
from moprl.envs.ground_truth import GROUND_TRUTH_REWARDS
from moprl.envs.itch import ARM_RADIUS


def test_check_env_specs_single_and_serial():
    check_env_specs(ItchScratchEnv(seed=0, horizon=10))
    env = SerialEnv(3, lambda: ItchScratchEnv(horizon=10))
    try:
        check_env_specs(env)
        assert env.batch_size == torch.Size([3])
    finally:
        env.close()


def test_horizon_truncates_without_termination():
    td = ItchScratchEnv(seed=0, horizon=7).rollout(100)
    assert td.shape == (7,)
    assert td[keys.NEXT, keys.TRUNCATED][-1].item() and not td[keys.NEXT, keys.TRUNCATED][:-1].any()
    assert not td[keys.NEXT, keys.TERMINATED].any()


def test_seeding_is_deterministic_and_itch_is_randomised():
    def rollout(seed):
        env = ItchScratchEnv(seed=seed, horizon=10)
        torch.manual_seed(seed)
        return env, env.rollout(10, RandomPolicy(env.action_spec))

    (_, a), (_, b), (_, c) = rollout(3), rollout(3), rollout(4)
    assert torch.equal(a[keys.NEXT_OBS], b[keys.NEXT_OBS])
    assert not torch.equal(a[keys.OBS][0], c[keys.OBS][0])
    env = ItchScratchEnv(horizon=10)
    itches = []
    for s in range(20):
        env.set_seed(s)
        obs = env.reset()[keys.OBS]
        assert 0.1 <= float(obs[2]) <= 0.2 and float(obs[:2].abs().max()) == 0.0 and float(obs[3]) == 0.0
        itch = env.physics.itch_position()
        assert abs(math.hypot(itch[1], itch[2]) - ARM_RADIUS) < 1e-9  # on the arm's surface
        assert abs(itch[0]) <= 0.1 and abs(math.degrees(math.atan2(itch[1], itch[2]))) <= 60
        itches.append(itch)
    spread = torch.as_tensor(np.stack(itches)).std(0)
    assert spread[0] > 0.03 and spread[1] > 0.01


def test_action_moves_servo_targets_relative():
    env = ItchScratchEnv(seed=0)
    td = env.reset()
    for a, axis in (([1.0, 0, 0], 0), ([0, -0.5, 0], 1)):
        before = td[keys.OBS].clone()
        td = env.step(td.set(keys.ACTION, torch.tensor(a)))["next"]
        moved = td[keys.OBS][:3] - before[:3]
        assert moved[axis] == pytest.approx(0.03 * a[axis], abs=0.004)


def test_reward_at_hand_checked_points():
    s = torch.tensor([
        [0.0, 0.0, 0.01, 4.0],     # on the itch, gentle: -0.01 + 10
        [0.0, 0.0, 0.01, 12.0],    # on the itch, too hard: no bonus
        [0.0, 0.0, 0.01, 0.0],     # close, no contact: no bonus
        [0.03, 0.0, 0.04, 2.0],    # 5 cm away (contact elsewhere): no bonus
    ])
    a = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.6, 0.8, 0.0]])
    r = itch_reward(s, a)
    assert torch.allclose(r, torch.tensor([9.99, -0.01, -0.01, -0.05 - 0.01]), atol=1e-6)
    # batched [N, 2, H, D], as the labeler calls it on imagined pairs
    assert itch_reward(torch.zeros(5, 2, 7, 4), torch.zeros(5, 2, 7, 3)).shape == (5, 2, 7)
    assert GROUND_TRUTH_REWARDS["itch"] is itch_reward
    with pytest.raises(ValueError, match="actions"):
        itch_reward(s, None)
    with pytest.raises(ValueError, match=r"\[..., 4\]"):
        itch_reward(torch.zeros(3, 2), torch.zeros(3, 3))
    # the bonus condition alone, on the same points: only the gentle touch on the itch scratches
    assert itch_scratching(s).tolist() == [True, False, False, False]
    assert torch.equal(itch_scratching(s), (itch_reward(s, torch.zeros(4, 3)) > 5))
    with pytest.raises(ValueError, match="itch_scratching"):
        itch_scratching(torch.zeros(3, 2))


def test_env_reward_is_the_ground_truth_of_next_state_and_action():
    env = ItchScratchEnv(seed=1, horizon=20)
    torch.manual_seed(0)
    td = env.rollout(20, RandomPolicy(env.action_spec))
    expected = itch_reward(td[keys.NEXT_OBS], td[keys.ACTION])
    assert torch.allclose(td[keys.NEXT_REWARD].squeeze(-1), expected, atol=1e-5)


@pytest.mark.parametrize("seed", [0, 5])
def test_proportional_controller_reaches_the_itch_and_earns_the_bonus(seed):
    env = ItchScratchEnv(seed=seed, horizon=30)
    td = env.rollout(30, ItchReachController())
    last = td[keys.NEXT_OBS][-10:]
    assert (last[:, :3].norm(dim=-1) < 0.025).all()
    assert ((last[:, 3] > 0) & (last[:, 3] < 10)).all()
    assert (td[keys.NEXT, keys.TIP_FORCE][-10:] > 0).all()
    assert (td[keys.NEXT_REWARD][-10:] > 9).all()
    # random actions from the same start never get the bonus
    torch.manual_seed(0)
    rand = ItchScratchEnv(seed=seed, horizon=30).rollout(30, RandomPolicy(env.action_spec))
    assert td[keys.NEXT_REWARD].sum() > rand[keys.NEXT_REWARD].sum() + 100


@pytest.mark.parametrize(
    "kwargs, name",
    [({"horizon": 0}, "horizon"), ({"step_size": 0.5}, "step_size"), ({"itch_along": 0.2}, "itch_along"),
     ({"itch_around": 120}, "itch_around"), ({"start_height": (0.2, 0.1)}, "start_height"),
     ({"substeps": 0}, "substeps"), ({"timestep": -1.0}, "timestep")],
)
def test_bad_options_name_the_option(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ItchScratchEnv(**kwargs)
