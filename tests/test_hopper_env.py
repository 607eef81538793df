"""HopperBackflipEnv: specs, the authors' settings, the backflip reward and the rotation counter."""

from __future__ import annotations

import math

import pytest
import torch
from torchrl.envs import SerialEnv
from torchrl.envs.utils import RandomPolicy, check_env_specs

pytest.importorskip("gymnasium")

from moprl import keys  # noqa: E402
from moprl.envs import HopperBackflipEnv, backward_rotations, hopper_backflip_reward  # noqa: E402
from moprl.envs.ground_truth import GROUND_TRUTH_REWARDS, hopper_rotations  # noqa: E402


def test_check_env_specs_single_and_serial():
    check_env_specs(HopperBackflipEnv(seed=0))
    env = SerialEnv(2, lambda: HopperBackflipEnv())
    try:
        check_env_specs(env)
    finally:
        env.close()


def test_gravity_frame_skip_and_noise_are_applied():
    env = HopperBackflipEnv(seed=0)
    assert env.gravity.tolist() == [0.0, 0.0, -5.0]
    assert env.unwrapped.model.opt.gravity[2] == -5.0
    assert env.unwrapped.frame_skip == 12 and env.unwrapped.dt == pytest.approx(0.024)
    assert env.unwrapped._reset_noise_scale == 0.005
    obs = env.reset()[keys.OBS]
    assert obs.shape == (11,) and obs.dtype == torch.float32
    assert (obs[1:5].abs() <= 0.005 + 1e-6).all()  # the angles start within the noise
    # the gravity is the one the simulation uses: the same zero-torque episode differs under -9.81
    def heights(g):
        e = HopperBackflipEnv(seed=0, gravity=g)
        return e.rollout(40, lambda td: td.set(keys.ACTION, torch.zeros(3)))[keys.NEXT_OBS][:, 0]

    assert heights(-5.0)[-1] != pytest.approx(float(heights(-9.81)[-1]), abs=1e-3)


def test_no_early_termination_over_40_random_steps():
    env = HopperBackflipEnv(seed=1)
    torch.manual_seed(0)
    td = env.rollout(100, RandomPolicy(env.action_spec), break_when_any_done=True)
    assert td.shape == (40,)
    assert not td[keys.NEXT, keys.TERMINATED].any()
    assert td[keys.NEXT, keys.TRUNCATED][-1].item() and not td[keys.NEXT_DONE][:-1].any()


def test_env_reward_is_backflip_reward_of_previous_observation():
    env = HopperBackflipEnv(seed=2)
    torch.manual_seed(0)
    td = env.rollout(40, RandomPolicy(env.action_spec))
    expected = hopper_backflip_reward(td[keys.OBS], td[keys.ACTION])
    assert torch.allclose(td[keys.NEXT_REWARD].squeeze(-1), expected, atol=1e-5)
    assert GROUND_TRUTH_REWARDS["hopper"] is hopper_backflip_reward


def test_backflip_reward_at_hand_checked_points():
    ob = torch.zeros(2, 11)
    ob[:, 0] = 1.0          # height
    ob[0, 7] = -2.0         # pitching backward at 2 rad/s
    ob[0, 8:11] = torch.tensor([1.0, 2.0, 0.0])
    ob[0, 5] = -1.0         # sliding backward
    ob[1, 7] = 1.0          # pitching forward
    a = torch.tensor([[0.5, 0.5, 1.0], [0.0, 0.0, 0.0]])
    # 2 * (1 + 0.3 + 0.1 * 1.5 + 0.05 * 1) = 3.0 ; -1 * (1 + 0.3) = -1.3
    assert torch.allclose(hopper_backflip_reward(ob, a), torch.tensor([3.0, -1.3]))
    assert hopper_backflip_reward(torch.zeros(4, 2, 6, 11), torch.zeros(4, 2, 6, 3)).shape == (4, 2, 6)
    with pytest.raises(ValueError, match="actions"):
        hopper_backflip_reward(ob, None)


def test_rotation_counter_on_synthetic_traces():
    turn = 2 * math.pi
    back = torch.linspace(0, -2.5 * turn, 200)
    assert int(backward_rotations(back)) == 2
    assert int(backward_rotations(torch.linspace(0, 3 * turn, 200))) == 0  # forward rotations don't count
    assert int(backward_rotations(torch.linspace(0, -0.95 * turn, 50))) == 0
    # one back, then forward again: the peak counts once
    there_and_back = torch.cat([torch.linspace(0, -1.2 * turn, 50), torch.linspace(-1.2 * turn, 0.5 * turn, 50)])
    assert int(backward_rotations(there_and_back)) == 1
    # rocking back and forth by 0.6 turn five times is no backflip
    rock = -0.3 * turn * (1 - torch.cos(torch.linspace(0, 10 * math.pi, 400)))
    assert int(backward_rotations(rock)) == 0
    # a trace wrapped into [-pi, pi) reads the same as the unwrapped one
    wrapped = torch.remainder(back + math.pi, turn) - math.pi
    assert int(backward_rotations(wrapped)) == 2
    assert backward_rotations(torch.stack([back, -back])).tolist() == [2, 0]
    # the rollout form prepends the start observation
    obs = torch.zeros(1, 40, 11)
    nxt = torch.zeros(1, 40, 11)
    nxt[0, :, 1] = torch.linspace(-turn / 40, -1.1 * turn, 40)
    assert hopper_rotations(obs, nxt).tolist() == [1]


@pytest.mark.parametrize("kwargs, name", [({"horizon": 0}, "horizon"), ({"frame_skip": 0}, "frame_skip"),
                                          ({"reset_noise": -1.0}, "reset_noise"), ({"gravity": "x"}, "gravity")])
def test_bad_options_name_the_option(kwargs, name):
    with pytest.raises(ValueError, match=name):
        HopperBackflipEnv(**kwargs)


def test_seeding_is_deterministic():
    def rollout(seed):
        env = HopperBackflipEnv(seed=seed, horizon=10)
        torch.manual_seed(0)
        return env.rollout(10, RandomPolicy(env.action_spec))

    a, b, c = rollout(3), rollout(3), rollout(4)
    assert torch.equal(a[keys.NEXT_OBS], b[keys.NEXT_OBS])
    assert not torch.equal(a[keys.OBS][0], c[keys.OBS][0])


def test_simulator_dynamics_of_the_planner_limits_benchmark_matches_the_env(load_benchmark):
    # benchmarks/hopper_planner_limits.py plans on the true simulator stepped from each observation;
    # that model must reproduce the env's own transitions (below the ±10 velocity clip)
    mod = load_benchmark("hopper_planner_limits")
    model = mod.SimulatorDynamics()
    env = HopperBackflipEnv(seed=3)
    td = env.rollout(6, RandomPolicy(env.action_spec))
    assert td[keys.NEXT_OBS][..., 5:].abs().max() < 10  # no clipped velocity in this check
    pred, _ = model.predict(td[keys.OBS], td[keys.ACTION])
    torch.testing.assert_close(pred, td[keys.NEXT_OBS], atol=1e-4, rtol=1e-4)
