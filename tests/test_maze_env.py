"""MazeEnv: specs, seeding, ground truth, walls, options and pixels."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import RandomPolicy, check_env_specs

from moprl import keys
from moprl.envs import MazeEnv, maze_cost, maze_reward, maze_success
from moprl.envs.maze import PAPER_WALLS, MazeWaypointController


@pytest.mark.parametrize("from_pixels", [False, True])
def test_check_env_specs_single(from_pixels):
    check_env_specs(MazeEnv(seed=0, stepping="coarse", from_pixels=from_pixels))


def test_check_env_specs_batched_serial_and_parallel():
    check_env_specs(SerialEnv(4, lambda: MazeEnv(stepping="coarse")))
    env = ParallelEnv(2, functools.partial(MazeEnv, stepping="coarse"))
    try:
        check_env_specs(env)
        assert env.batch_size == torch.Size([2])
    finally:
        env.close()


def test_horizon_truncates_without_termination():
    env = MazeEnv(seed=0, stepping="coarse", horizon=7)
    td = env.rollout(100)
    assert td.shape == (7,)
    assert td[keys.NEXT, keys.TRUNCATED][-1].item() and not td[keys.NEXT, keys.TRUNCATED][:-1].any()
    assert not td[keys.NEXT, keys.TERMINATED].any()


def test_seeding_is_deterministic():
    def rollout(seed):
        env = MazeEnv(seed=seed, stepping="coarse")
        torch.manual_seed(seed)
        return env.rollout(10, RandomPolicy(env.action_spec))

    a, b, c = rollout(3), rollout(3), rollout(4)
    assert torch.equal(a[keys.NEXT_OBS], b[keys.NEXT_OBS])
    assert not torch.equal(a[keys.OBS][0], c[keys.OBS][0])
    env = MazeEnv(stepping="coarse")
    env.set_seed(11)
    s1 = env.reset()[keys.OBS]
    env.set_seed(11)
    assert torch.equal(s1, env.reset()[keys.OBS])


def test_start_distribution_and_reset_to_state():
    env = MazeEnv(seed=0, stepping="coarse")
    starts = torch.stack([env.reset()[keys.OBS] for _ in range(50)])
    assert (starts[:, 0] >= -0.22).all() and (starts[:, 0] <= -0.13).all()
    assert (starts[:, 1].abs() <= 0.25).all()
    td = env.reset(TensorDict({keys.OBS: torch.tensor([0.2, 0.0])}, []))
    assert torch.allclose(td[keys.OBS], torch.tensor([0.2, 0.0]))


def test_quasi_static_free_space_displacement():
    # In free space one step moves the agent by about 0.0618 * action.
    env = MazeEnv(seed=0)
    td = env.reset(TensorDict({keys.OBS: torch.tensor([-0.05, 0.15])}, []))
    td[keys.ACTION] = torch.tensor([1.0, -0.5])
    out = env.step(td)[keys.NEXT_OBS]
    assert torch.allclose(out, torch.tensor([-0.05 + 0.0618, 0.15 - 0.0309]), atol=2e-3)


@pytest.mark.parametrize(
    "xy, expected",
    [
        ((-0.2, 0.0), (-0.05) ** 2 + 2 * 0.125**2 + 0.215 + 0.29125),
        ((-0.15, -0.125), 0.0 + 0.215 + 0.29125),  # x == -0.15 falls in the middle piece
        ((0.0, 0.0), 0.15**2 + 2 * 0.125**2 + 0.29125),
        ((0.15, 0.125), 0.01 + 2 * 0.375**2),
        ((0.25, -0.25), 0.0),
    ],
)
def test_cost_piecewise_formula(xy, expected):
    if xy == (-0.15, -0.125):
        expected = (-0.3) ** 2 + 2 * (-0.25) ** 2 + 0.29125
    got = float(maze_cost(torch.tensor(xy)))
    assert math.isclose(got, expected, rel_tol=1e-6, abs_tol=1e-7)
    assert math.isclose(float(maze_reward(torch.tensor(xy))), -expected, rel_tol=1e-6, abs_tol=1e-7)


def test_cost_is_vectorised_over_batch_and_time():
    states = torch.rand(3, 5, 30, 2) * 0.6 - 0.3
    c = maze_cost(states)
    assert c.shape == (3, 5, 30)
    assert torch.allclose(c[1, 2, 7], maze_cost(states[1, 2, 7]))
    with pytest.raises(ValueError, match="states shaped"):
        maze_cost(torch.zeros(4, 3))


def test_success_rule():
    assert maze_success(torch.tensor([0.25, -0.25]))
    assert maze_success(torch.tensor([0.25 + 0.06, -0.25 + 0.0]))  # RMS distance 0.0424
    assert not maze_success(torch.tensor([0.25 - 0.08, -0.25]))


def test_env_reward_is_ground_truth_of_next_state():
    env = MazeEnv(seed=1, stepping="coarse")
    td = env.rollout(5)
    assert torch.allclose(td[keys.NEXT_REWARD].squeeze(-1), maze_reward(td[keys.NEXT_OBS]))


def _crossings_ok(prev, nxt, walls, radius):
    for wx, lo, hi in walls:
        crossed = (prev[:, 0] - wx) * (nxt[:, 0] - wx) < 0
        if crossed.any():
            p, n = prev[crossed], nxt[crossed]
            frac = (wx - p[:, 0]) / (n[:, 0] - p[:, 0])
            y = p[:, 1] + frac * (n[:, 1] - p[:, 1])
            if ((y < lo + radius - 0.02) | (y > hi - radius + 0.02)).any():
                return False
    return True


@pytest.mark.parametrize("stepping", ["faithful", "coarse"])
def test_agent_never_crosses_a_wall(stepping):
    torch.manual_seed(0)
    env = SerialEnv(4, lambda: MazeEnv(stepping=stepping))
    env.set_seed(0)
    td = env.rollout(30, RandomPolicy(env.action_spec))
    prev = td[keys.OBS].reshape(-1, 2)
    nxt = td[keys.NEXT_OBS].reshape(-1, 2)
    assert _crossings_ok(prev, nxt, PAPER_WALLS, 0.04)
    # and the agent stays inside the arena, off the walls' thickness
    assert (nxt.abs() <= 0.3).all()
    for wx, lo, hi in PAPER_WALLS:
        inside_wall = ((nxt[:, 0] - wx).abs() < 0.01 + 0.04 - 2e-3) & ((nxt[:, 1] < lo) | (nxt[:, 1] > hi))
        assert not inside_wall.any()


def test_pushing_into_a_wall_stops_at_it():
    env = MazeEnv()
    td = env.reset(TensorDict({keys.OBS: torch.tensor([-0.2, -0.25])}, []))
    for _ in range(5):
        td[keys.ACTION] = torch.tensor([2.0, 0.0])
        td = env.step(td)["next"]
    x = float(td[keys.OBS][0])
    assert x < -0.1 - 0.01 - 0.04 + 3e-3  # blocked by the lower part of the left wall


def _largest_step(physics_version: int, stepping: str = "coarse", episodes: int = 40) -> float:
    """The largest one-step move along an axis of the agent under bang-bang and uniform random forces."""
    env = MazeEnv(seed=0, stepping=stepping, physics_version=physics_version)
    rng = np.random.default_rng(0)
    worst = 0.0
    for ep in range(episodes):
        td = env.reset()
        for _ in range(30):
            a = rng.uniform(-2, 2, 2) if ep % 2 else 2.0 * np.sign(rng.uniform(-1, 1, 2))
            td[keys.ACTION] = torch.tensor(a, dtype=torch.float32)
            nxt = env.step(td)["next"]
            worst = max(worst, float((nxt[keys.OBS] - td[keys.OBS]).abs().max()))
            td = nxt
    return worst


# In free space the full force moves the agent 0.1246 along an axis in one coarse step.
FREE_STEP = 0.1246


def test_contacts_never_throw_the_agent():
    # Version 2: an action moves the agent at most a little more than it would in free space
    # (the settling pushes it out of a wall by at most a few mm first), also out of corners.
    assert _largest_step(2) < FREE_STEP + 0.02


def test_physics_version_1_reproduces_the_corner_throw():
    # The physics of the results made before the fix: out of a corner the agent could fly 0.3 m or more.
    assert _largest_step(1) > 0.3


def test_pushing_into_a_corner_keeps_the_agent_there():
    # The goal sits in a corner: a planner pushing into it must find the agent there after every step.
    env = MazeEnv(seed=0, stepping="coarse")
    td = env.reset(TensorDict({keys.OBS: torch.tensor([0.2, -0.2])}, []))
    for step in range(8):
        td[keys.ACTION] = torch.tensor([2.0, -2.0])
        td = env.step(td)["next"]
        if step > 0:  # the first step takes it into the corner
            assert torch.allclose(td[keys.OBS], torch.tensor([0.26, -0.26]), atol=3e-3), (step, td[keys.OBS])


def test_custom_wall_layout_changes_the_physics():
    # Move the left opening to the bottom: the agent pushed right at y = -0.25 passes now.
    env = MazeEnv(walls=((-0.1, -0.3, -0.15), (0.1, 0.03, 0.28)))
    td = env.reset(TensorDict({keys.OBS: torch.tensor([-0.2, -0.25])}, []))
    for _ in range(2):
        td[keys.ACTION] = torch.tensor([2.0, 0.0])
        td = env.step(td)["next"]
    assert float(td[keys.OBS][0]) > -0.05


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"f_max": -1.0}, "f_max"),
        ({"f_max": float("nan")}, "f_max"),
        ({"stepping": "fast"}, "stepping"),
        ({"from_pixels": "yes"}, "from_pixels"),
        ({"image_size": 3}, "image_size"),
        ({"horizon": 0}, "horizon"),
        ({"agent_radius": 0.5}, "agent_radius"),
        ({"walls": ((0.5, 0.0, 0.1),)}, "walls"),
        ({"walls": ((0.0, 0.2, 0.1),)}, "walls"),
        ({"walls": ((0.0, 0.1),)}, "walls"),
        ({"start_region": (-0.1, -0.2, 0.0, 0.1)}, "start_region"),
        ({"start_region": (0.0, 0.1)}, "start_region"),
        ({"goal": (1.0, 0.0)}, "goal"),
        ({"physics_version": 3}, "physics_version"),
        ({"physics_version": True}, "physics_version"),
    ],
)
def test_invalid_options_raise_value_error_naming_the_option(kwargs, name):
    with pytest.raises(ValueError, match=name):
        MazeEnv(**kwargs)


def test_reset_state_is_validated():
    env = MazeEnv(stepping="coarse")
    with pytest.raises(ValueError, match="reset state"):
        env.reset(TensorDict({keys.OBS: torch.tensor([float("nan"), 0.0])}, []))


def test_pixel_frame_shows_agent_at_state():
    env = MazeEnv(seed=0, from_pixels=True, stepping="coarse")
    for xy in [(-0.2, 0.1), (0.0, -0.2), (0.22, 0.2)]:
        td = env.reset(TensorDict({keys.STATE: torch.tensor(xy)}, []))
        frame = td[keys.OBS]
        assert frame.shape == (1, 64, 64) and frame.dtype == torch.uint8
        assert torch.allclose(td[keys.STATE], torch.tensor(xy))
        ys, xs = np.nonzero(frame[0].numpy() > 200)
        col = (xy[0] + 0.3) / 0.6 * 64 - 0.5
        row = (0.3 - xy[1]) / 0.6 * 64 - 0.5
        assert abs(xs.mean() - col) < 1.0 and abs(ys.mean() - row) < 1.0
        # the agent's disc covers about pi * r^2 in pixels (r = 0.04 m = 4.27 px)
        assert 40 < len(xs) < 75


def test_waypoint_controller_solves_the_maze():
    succ = 0
    for seed in range(4):
        env = MazeEnv(seed=seed, stepping="coarse")
        td = env.rollout(30, MazeWaypointController())
        succ += int(env.success(td[keys.NEXT_OBS][-1]))
        assert env.action_spec.is_in(td[keys.ACTION])
    assert succ >= 3
