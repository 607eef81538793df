"""The true-simulator planning env: it steps exactly as the real env, and CEM on it with the true reward
plans well (the ceiling reference of the itch page)."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import TransformedEnv

from moprl import keys
from moprl.envs import ItchScratchEnv, MazeEnv, itch_reward
from moprl.envs.simulator_env import SimulatorModelEnv, SimulatorState
from moprl.planning import CEMPlanner


def _itch(seed: int, horizon: int = 20) -> TransformedEnv:
    return TransformedEnv(ItchScratchEnv(seed=seed, horizon=horizon), SimulatorState())


def test_a_simulated_step_equals_the_real_step():
    real = _itch(3)
    td = real.reset()
    sim = SimulatorModelEnv(real.base_env, itch_reward)
    state = td.select(keys.OBS, keys.SIM_STATE).unsqueeze(0).expand(2).clone()
    actions = torch.rand(6, 3, generator=torch.Generator().manual_seed(0)) * 2 - 1
    for a in actions:
        out = sim.step(state.set(keys.ACTION, a.expand(2, 3).clone()))["next"]
        td = real.step(td.set(keys.ACTION, a))["next"]
        torch.testing.assert_close(out[keys.OBS], td[keys.OBS].expand(2, 4), rtol=0, atol=0)
        torch.testing.assert_close(out[keys.SIM_STATE], td[keys.SIM_STATE].expand(2, 6), rtol=0, atol=0)
        torch.testing.assert_close(out[keys.REWARD][0], td[keys.REWARD], rtol=0, atol=1e-5)
        state = out.select(keys.OBS, keys.SIM_STATE)
    assert td[keys.SIM_STATE].dtype == torch.float64


def test_the_real_env_is_not_moved_by_planning():
    real = _itch(4)
    td = real.reset()
    before = real.base_env.physics.get_state().copy()
    sim = SimulatorModelEnv(real.base_env, itch_reward)
    sim.rollout(5, auto_reset=False, tensordict=td.select(keys.OBS, keys.SIM_STATE).expand(3).clone())
    assert (real.base_env.physics.get_state() == before).all()


def test_cem_on_the_simulator_beats_random_actions():
    real = _itch(5, horizon=12)
    sim = SimulatorModelEnv(real.base_env, itch_reward)
    planner = CEMPlanner(sim, 4, 3, 40, 8, generator=torch.Generator().manual_seed(0))
    planned = real.rollout(12, planner)[keys.NEXT_REWARD].sum()
    torch.manual_seed(0)
    rand = _itch(5, horizon=12).rollout(12)[keys.NEXT_REWARD].sum()
    assert planned > rand + 10.0  # it reaches the itch and earns the scratch bonus at least once


def test_bad_envs_are_refused():
    with pytest.raises(TypeError, match="DMControlTimeLimitEnv"):
        SimulatorModelEnv(torch.nn.Linear(1, 1), itch_reward)
    with pytest.raises(TypeError, match="callable"):
        SimulatorModelEnv(ItchScratchEnv(seed=0, horizon=2), None)
    maze = MazeEnv(horizon=2, from_pixels=True, image_size=16)
    with pytest.raises(ValueError, match="flat state observation"):
        SimulatorModelEnv(maze, itch_reward)
