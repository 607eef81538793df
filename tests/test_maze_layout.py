"""The maze's ground truth as a function of its layout, and the three synthetic users on the paper's maze.

The paper's layout must give today's cost bit for bit; each user's cost, success rule, demonstrator, env reward,
plots and labeling-page drawing follow that user's goal; the dynamics and specs do not.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from moprl import keys
from moprl.domains import make_domain
from moprl.domains.maze import MAZE_USERS, MazeLayout, MazeLowDim, draw_maze
from moprl.envs import MazeEnv, maze_cost, maze_reward
from moprl.envs.ground_truth import MAZE_GATES, MAZE_W1, MAZE_W2, maze_gates, maze_path, maze_path_cost
from moprl.envs.maze import MazeWaypointController
from moprl.pretrain.demos import collect_demos

CONF = str(Path(__file__).resolve().parents[1] / "moprl_recipes" / "conf")
GOALS = {"A": (0.25, -0.25), "B": (0.25, 0.25), "C": (-0.25, 0.25)}


def _todays_maze_cost(s: torch.Tensor) -> torch.Tensor:
    """Frozen copy of ``maze_cost`` as moprl computed it before the layout (commit 4c8e056)."""
    x, y = s[..., 0], s[..., 1]
    left = (x - (-0.15)) ** 2 + 2 * (y - (-0.125)) ** 2 + 0.215 + 0.29125
    middle = (x - 0.15) ** 2 + 2 * (y - 0.125) ** 2 + 0.29125
    right = (x - 0.25) ** 2 + 2 * (y - (-0.25)) ** 2
    return torch.where(x < -0.15, left, torch.where(x < 0.15, middle, right))


def _grid(dtype=torch.float32, n: int = 241) -> torch.Tensor:
    axis = torch.linspace(-0.3, 0.3, n, dtype=dtype)
    borders = torch.tensor([-0.15, 0.15, -0.1, 0.1, 0.25, -0.25, -0.125, 0.125], dtype=dtype)
    axis = torch.cat([axis, borders, borders + 1e-7, borders - 1e-7])  # either side of each room border
    return torch.stack(torch.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)


# ------------------------------------------------------------------------------ the paper's layout, unchanged
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_the_paper_layouts_cost_is_todays_bit_for_bit(dtype):
    # torch.equal, no tolerance: each room's piece is computed with today's operations in today's order, and
    # the offsets derived from the path (W1 -> W2, W2 -> goal) are today's literals exactly, even in float64
    g = torch.Generator().manual_seed(0)
    states = torch.cat([_grid(dtype), (torch.rand(20000, 2, generator=g, dtype=dtype) - 0.5) * 0.7])
    expected = _todays_maze_cost(states)
    lay = MazeLayout()
    for got in (lay.cost(states), maze_path_cost(states), maze_cost(states), -make_domain("maze_lowdim").reward_fn(states),
                -maze_reward(states), -lay.reward(states)):
        assert got.dtype == dtype and torch.equal(got, expected)
    batched = states[:600].reshape(3, 4, 50, 2)  # any leading dims
    assert torch.equal(lay.cost(batched), _todays_maze_cost(batched))


@pytest.mark.parametrize("goal", [tuple(u["goal"]) for u in MAZE_USERS.values()] + [(0.3, -0.3)])
@pytest.mark.parametrize("walls", [None, [(0.1, -0.2, 0.0)]])
def test_the_envs_per_step_cost_is_the_tensor_cost_bit_for_bit(goal, walls):
    # the env's reward (python floats, one position a step) must be the float64 tensor cost exactly: no
    # tolerance, on the room borders and either side of them, for every user and another layout
    from moprl.envs.ground_truth import maze_path_cost_xy

    gates = MAZE_GATES if walls is None else maze_gates(walls)
    g = torch.Generator().manual_seed(1)
    states = torch.cat([_grid(torch.float64), (torch.rand(3000, 2, generator=g, dtype=torch.float64) - 0.5) * 0.7])
    expected = maze_path_cost(states, gates, goal)
    got = torch.tensor([maze_path_cost_xy(x, y, gates, goal) for x, y in states.tolist()], dtype=torch.float64)
    assert torch.equal(got, expected)
    env = MazeEnv(stepping="coarse", goal=goal, **({} if walls is None else {"walls": walls}))
    td = env.rollout(3)
    torch.testing.assert_close(td["next", "reward"].squeeze(-1).double(),
                               -maze_path_cost(td["next", "observation"].double(), gates, goal), rtol=0, atol=1e-6)


def test_the_paper_waypoints_and_offsets_are_derived_from_its_walls_and_goal():
    lay = MazeLayout()
    assert lay.gates == MAZE_GATES == (MAZE_W1, MAZE_W2) == maze_gates(lay.walls)
    assert lay.waypoints == (MAZE_W1, MAZE_W2)  # the path from the start region to the goal
    assert maze_path(0, lay.gates, lay.goal) == (MAZE_W1, MAZE_W2, lay.goal)
    seg = [float(lay.cost(torch.tensor([p], dtype=torch.float64))[0]) for p in (MAZE_W1, MAZE_W2)]
    assert seg == [0.215 + 0.29125, 0.29125]  # cost(W1) = W1 -> W2 -> goal, cost(W2) = W2 -> goal
    # the gates do not depend on the order the walls are given in; two walls at one x have no room between
    assert maze_gates(tuple(reversed(lay.walls))) == lay.gates
    with pytest.raises(ValueError, match="same x"):
        MazeLayout(walls=((0.0, -0.1, 0.1), (0.0, 0.1, 0.2)))
    with pytest.raises(ValueError, match="same x"):
        MazeEnv(walls=((0.0, -0.1, 0.1), (0.0, 0.1, 0.2)))


# ------------------------------------------------------------------------------ users
def test_the_three_users_and_their_layouts():
    assert {k: tuple(v["goal"]) for k, v in MAZE_USERS.items()} == GOALS
    json.dumps(MAZE_USERS)  # plain values: a benchmark may write them into its JSON
    base = make_domain("maze_lowdim", stepping="coarse")
    for name, goal in GOALS.items():
        user = base.for_user(name)
        assert isinstance(user, MazeLowDim) and user.layout.goal == goal and user.user() == {"goal": list(goal)}
        assert user.layout.walls == base.layout.walls and user.world_params() == base.world_params()
        assert user.world_identity() == base.world_identity()
    assert base.for_user("C").layout.waypoints == ()  # the goal is in the start room: no opening to pass
    assert base.for_user("B").layout.waypoints == (MAZE_W1, MAZE_W2)
    assert MazeLowDim.user_params == ("goal",)
    with pytest.raises(KeyError, match="no user 'Z'"):
        base.for_user("Z")
    with pytest.raises(ValueError, match="not user parameters"):
        base.for_user({"walls": []})


def test_world_params_leave_the_user_out_and_are_json():
    dom = make_domain("maze_lowdim", stepping="coarse", goal=(0.25, 0.25), walls=[[-0.1, -0.13, 0.22]])
    assert dom.world_params() == {"stepping": "coarse", "walls": [[-0.1, -0.13, 0.22]]}
    json.dumps(dom.world_params()) and json.dumps(dom.world_identity())
    ident = dom.world_identity()["params"]
    assert ident["stepping"] == "coarse" and ident["f_max"] == 2.0 and "goal" not in ident and "seed" not in ident
    # defaults given or left out describe one world
    assert make_domain("maze_lowdim", f_max=2.0).world_identity() == make_domain("maze_lowdim").world_identity()
    assert make_domain("maze_lowdim", f_max=1.0).world_identity() != make_domain("maze_lowdim").world_identity()
    # frames draw the goal's marker: with pixels the goal is part of what the world model sees
    pix = make_domain("maze_lowdim", from_pixels=True, goal=[0.25, 0.25])
    assert pix.world_params()["goal"] == [0.25, 0.25] and pix.world_identity()["params"]["goal"] == [0.25, 0.25]
    assert make_domain("itch").user_params == () and make_domain("itch", horizon=9).world_params() == {"horizon": 9}


@pytest.mark.parametrize("name", sorted(GOALS))
def test_each_users_cost_is_lowest_at_its_goal(name):
    lay = make_domain("maze_lowdim").for_user(name).layout
    grid = _grid(torch.float64, n=121)
    cost = lay.cost(grid)
    at_goal = (grid - torch.tensor(GOALS[name], dtype=torch.float64)).abs().max(-1).values < 1e-12
    assert at_goal.any() and bool((cost[at_goal] == 0).all()) and bool((cost[~at_goal] > 0).all())
    others = [g for n, g in GOALS.items() if n != name]
    assert bool((lay.cost(torch.tensor(others, dtype=torch.float64)) > 0.05).all())


@pytest.mark.parametrize("goal_room", [0, 1, 2, 3])
def test_a_goal_in_any_room_leads_through_the_openings_between(goal_room):
    walls = ((-0.15, -0.25, -0.05), (0.0, 0.05, 0.25), (0.15, -0.2, 0.0))  # not the paper's: gates mid-opening
    goals = [(-0.25, 0.2), (-0.07, -0.2), (0.07, 0.2), (0.25, -0.25)]
    lay = MazeLayout(walls=walls, goal=goals[goal_room])
    assert lay.gates == ((-0.15, -0.15), (0.0, 0.15), (0.15, -0.1))
    for start_room, start in enumerate([(-0.25, -0.25), (-0.07, 0.0), (0.07, -0.2), (0.25, 0.25)]):
        path = lay.path_from(start)
        through = lay.gates[start_room:goal_room] if start_room <= goal_room else lay.gates[goal_room:start_room][::-1]
        assert path == (*through, lay.goal)
        # along the path drawn through the openings (dense points on each segment) the cost never rises
        points = torch.tensor((start, *path), dtype=torch.float64)
        t = torch.linspace(0, 1, 200, dtype=torch.float64)[:, None]
        line = torch.cat([a + t * (b - a) for a, b in zip(points[:-1], points[1:], strict=True)])
        cost = lay.cost(line)
        assert bool((cost[1:] <= cost[:-1] + 1e-12).all()) and float(cost[-1]) < 1e-12


def test_the_success_rule_is_each_users():
    for name, goal in GOALS.items():
        dom = make_domain("maze_lowdim").for_user(name)
        g = torch.tensor(goal)
        finals = torch.stack([g, g + torch.tensor([0.06, 0.0]), g - torch.tensor([0.08, 0.0]),
                              *[torch.tensor(o) for n, o in GOALS.items() if n != name]])
        want = [True, True, False, False, False]  # RMS distance 0, 0.042, 0.057 and the other users' goals
        assert dom.layout.success(finals).tolist() == want
        rollout = TensorDict({keys.NEXT_OBS: finals[:, None, :]}, [5, 1])
        assert dom.success_fn(rollout).tolist() == want
        assert dom.make_env(seed=0).success(finals).tolist() == want


# ------------------------------------------------------------------------------ the real env and the demonstrator
def test_the_goal_changes_the_reward_but_not_the_dynamics():
    rollouts = {}
    for name in GOALS:
        dom = make_domain("maze_lowdim", stepping="coarse", horizon=12).for_user(name)
        env = dom.make_env(seed=4)
        torch.manual_seed(0)
        td = env.rollout(12, MazeWaypointController(gain=3.0, waypoints=((0.25, 0.25),)))
        rollouts[name] = td
        assert env.observation_spec == make_domain("maze_lowdim", stepping="coarse", horizon=12).make_env().observation_spec
        nxt = td[keys.NEXT_OBS]
        far_from_borders = ((nxt[..., 0].abs() - 0.15).abs() > 1e-4)  # float32 vs the physics' float64 there
        assert far_from_borders.all()
        assert torch.allclose(td[keys.NEXT_REWARD].squeeze(-1), dom.reward_fn(nxt), atol=1e-6)
    assert torch.equal(rollouts["A"][keys.NEXT_OBS], rollouts["C"][keys.NEXT_OBS])
    assert not torch.allclose(rollouts["A"][keys.NEXT_REWARD], rollouts["C"][keys.NEXT_REWARD])


@pytest.mark.parametrize("name", sorted(GOALS))
def test_the_scripted_demonstrator_reaches_each_users_goal_and_its_cost_falls(name):
    dom = make_domain("maze_lowdim", stepping="coarse").for_user(name)
    for policy in (dom.demonstrator(noise_std=0.0, gain=5.0), dom.reference_policy()):
        demos = collect_demos(dom.make_env, policy, 16, seed=123)
        pos = torch.cat([demos[keys.OBS][:, :1], demos[keys.NEXT_OBS]], 1)
        cost = dom.layout.cost(pos)
        assert int(dom.layout.success(pos[:, -1]).sum()) >= 14
        assert int((cost[:, 1:] > cost[:, :-1] + 1e-6).sum()) <= 2  # falls step by step along the path
        assert bool((cost[:, -1] < 0.05 * cost[:, 0]).all())


def test_the_waypoint_controller_goes_either_way_and_to_a_lone_goal():
    pos = torch.tensor([[0.2, 0.0], [0.16, 0.1], [0.0, 0.0], [-0.2, 0.0]])
    back = MazeWaypointController(gain=1.0, waypoints=((0.15, 0.125), (-0.15, -0.125), (-0.25, 0.25)))
    targets = back.action(pos) + pos  # gain 1, no clipping: the action points at the target
    assert torch.allclose(targets, torch.tensor([[0.15, 0.125], [-0.15, -0.125], [-0.15, -0.125], [-0.25, 0.25]]))
    lone = MazeWaypointController(gain=1.0, waypoints=((0.2, -0.2),))
    assert torch.allclose(lone.action(pos) + pos, torch.tensor([0.2, -0.2]).expand(4, 2))
    with pytest.raises(ValueError, match="waypoints"):
        MazeWaypointController(waypoints=())


# ------------------------------------------------------------------------------ drawing: the plots and the page
def test_the_plots_draw_the_layout_given():
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    lay = MazeLayout(walls=((-0.05, 0.0, 0.1),), goal=(-0.25, 0.25))
    ax = Figure().subplots()
    draw_maze(ax, lay)
    rects = sorted((round(r.get_x(), 6), round(r.get_y(), 6), round(r.get_width(), 6), round(r.get_height(), 6))
                   for r in ax.patches if isinstance(r, Rectangle))
    assert rects == [(-0.3, -0.3, 0.6, 0.6), (-0.06, -0.3, 0.02, 0.3), (-0.06, 0.1, 0.02, 0.2)]
    assert [tuple(line.get_xydata()[0]) for line in ax.lines] == [(-0.25, 0.25)]  # the goal's star
    # a domain's plots draw its own layout: user B's goal, not the paper's
    ax = Figure().subplots()
    draw_maze(ax, make_domain("maze_lowdim").for_user("B").layout)
    assert [tuple(line.get_xydata()[0]) for line in ax.lines] == [(0.25, 0.25)]
    assert len([r for r in ax.patches if isinstance(r, Rectangle)]) == 5  # the arena and two walls of two parts


def test_the_labeling_page_draws_the_domains_layout(tmp_path):
    dom = make_domain("maze_lowdim", walls=[[0.05, -0.1, 0.2]]).for_user("C")
    page = dom.render_trajectory(torch.tensor([[-0.2, 0.0], [-0.22, 0.1]]))
    assert page["goal"] == [-0.25, 0.25]
    assert page["walls"] == [{"x": 0.05, "opening": [-0.1, 0.2], "half_thickness": 0.01}]
    written = dom.plot(tmp_path, eval_rollout=collect_demos(dom.make_env, dom.reference_policy(), 2, seed=0))
    assert [p.name for p in written] == ["eval_trajectories.png"] and written[0].stat().st_size > 0


# ------------------------------------------------------------------------------ the recipes' config
def _compose(*overrides: str):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("mop_rl", overrides=list(overrides))


def test_a_user_is_an_optional_key_that_leaves_the_default_runs_hash_alone():
    from moprl_recipes.checks import ConfigError
    from moprl_recipes.domain_config import make_domain as make_cfg_domain
    from moprl_recipes.run_identity import config_hash, subset_hash

    cfg = _compose()
    assert "user" not in cfg.domain and "goal" not in cfg.domain.env
    # the domain group's keys and values hashed before this change (commit 4c8e056: 8d73d1b008, a figure
    # that only a change of the domain group moves; env.physics_version 2 moved it on 2026-12-23)
    assert subset_hash(cfg, ("domain.",))[0] == "8d03439686"
    assert make_cfg_domain(cfg).layout.goal == GOALS["A"]
    for name, goal in GOALS.items():
        user_cfg = _compose(f"+domain.user={name}")
        assert make_cfg_domain(user_cfg).layout.goal == goal and config_hash(user_cfg) != config_hash(cfg)
    with pytest.raises(ConfigError, match="domain.user must be one of"):
        make_cfg_domain(_compose("+domain.user=Z"))
    with pytest.raises(ConfigError, match="both set"):
        make_cfg_domain(_compose("+domain.user=B", "+domain.env.goal=[0.1,0.1]"))
