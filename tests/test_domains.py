"""Domain objects: the registry, the maze's unchanged ground truth, the labeling views, and a toy domain
defined only in this file that runs the MoP-RL recipe and the table benchmark end to end."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from moprl import keys
from moprl.domains import DOMAINS, Domain, MazeLayout, get_domain, make_domain, register_domain
from moprl.envs import ItchScratchEnv, MazeEnv, maze_reward, maze_success
from moprl.envs.ground_truth import MAZE_GOAL, MAZE_SUCCESS_DIST, MAZE_W1, MAZE_W2
from moprl.envs.maze import ARENA_HALF, PAPER_START, PAPER_WALLS
from moprl.envs.specs import time_limit_done_spec
from moprl_recipes import factories as F

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "moprl_recipes" / "conf")


# ------------------------------------------------------------------------------ a toy domain
GOAL = 0.8


class PointLineEnv(EnvBase):
    """A point on [-1, 1]: ``x' = clip(x + 0.25 a)``, starts in [-1, -0.5], no early end; the hidden reward
    is :func:`toy_reward` of the next position."""

    def __init__(self, horizon: int = 6, seed: int | None = None) -> None:
        super().__init__(batch_size=torch.Size([]))
        self.horizon = horizon
        self.observation_spec = Composite({keys.OBS: Bounded(-1.0, 1.0, shape=(1,), dtype=torch.float32)})
        self.action_spec = Bounded(-1.0, 1.0, shape=(1,), dtype=torch.float32)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        self.full_done_spec = time_limit_done_spec()
        self._gen = torch.Generator()
        self._set_seed(seed)

    def _set_seed(self, seed: int | None) -> None:
        self._gen.manual_seed(0 if seed is None else int(seed))

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is not None and keys.OBS in tensordict.keys():
            self._x = tensordict.get(keys.OBS).clone()
        else:
            self._x = -1.0 + 0.5 * torch.rand(1, generator=self._gen)
        self._t = 0
        out = TensorDict({keys.OBS: self._x.clone()}, [])
        out.update(self.full_done_spec.zero())
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._x = (self._x + 0.25 * tensordict.get(keys.ACTION)).clamp(-1.0, 1.0)
        self._t += 1
        end = torch.tensor([self._t >= self.horizon])
        return TensorDict({keys.OBS: self._x.clone(), keys.REWARD: toy_reward(self._x[None]).float(),
                           keys.DONE: end, keys.TRUNCATED: end.clone(), keys.TERMINATED: torch.zeros(1, dtype=bool)}, [])


def toy_reward(states: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:
    return -(states[..., 0] - GOAL) ** 2


@register_domain
class ToyLine(Domain):
    """A user's domain in one class: its env, its ground truth and its success rule."""

    name = "toy_line"
    env_cls = PointLineEnv

    @property
    def reward_fn(self):
        return toy_reward

    @property
    def success_fn(self):
        return self.success

    def success(self, rollout: TensorDictBase) -> torch.Tensor:
        return (rollout.get(keys.NEXT_OBS)[..., -1, 0] - GOAL).abs() < 0.1


@register_domain
class ToyTaughtByAPerson(ToyLine):
    """The same env with no ground truth at all: only a person could teach it."""

    name = "toy_person"

    @property
    def reward_fn(self):
        return None

    @property
    def success_fn(self):
        return None


TOY_YAML = """# the toy domain's config file: its name and its plain parameters
name: toy_line
obs_dim: 1
action_dim: 1
episode_length: ${.env.horizon}
env:
  horizon: 6
"""

TINY = [
    "exploration.num_trajectories=12",
    "dynamics.num_cells=32", "dynamics.depth=2", "dynamics.epochs=3", "dynamics.batch_size=64",
    "reward.num_cells=32", "reward.depth=2", "reward.epochs=3",
    "planner.horizon=5", "planner.iterations=3", "planner.population=32", "planner.elites=4",
    "train.queries_per_episode=2", "train.max_queries=5", "train.m_keep=3",
    "train.rnd_update_steps=5", "query.pool_size=10", "eval.num_rollouts=2",
    "logger=csv", "progress=false", "threads=1",
]


def _toy_overrides(tmp_path: Path, domain: str = "toy") -> list[str]:
    """A config folder with ``domain/toy.yaml``, put on hydra's search path, and the domain selected."""
    conf = tmp_path / "conf" / "domain"
    conf.mkdir(parents=True, exist_ok=True)
    (conf / "toy.yaml").write_text(TOY_YAML)
    return [f"hydra.searchpath=[file://{tmp_path / 'conf'}]", f"domain={domain}", f"worlds_dir={tmp_path}/worlds"]


def _compose(*overrides: str):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("mop_rl", overrides=list(overrides))


def test_toy_domain_runs_the_recipe_end_to_end(tmp_path):
    from moprl.preferences.audit import AuditLog
    from moprl_recipes.mop_rl.main import run

    cfg = _compose(*TINY, "train.num_episodes=3", "eval.every=3", f"run_dir={tmp_path / 'run'}",
                   *_toy_overrides(tmp_path))
    assert cfg.domain.name == "toy_line"
    res = run(cfg)
    assert res["episodes"] == 3 and res["num_queries"] == 5
    assert 0.0 <= res["eval/success_rate"] <= 1.0
    assert res["env_steps_exploration"] == 12 * 6 and res["env_steps_training"] == 3 * 6
    assert (tmp_path / "run" / "learning_curve.png").stat().st_size > 1000
    assert not (tmp_path / "run" / "eval_trajectories.png").exists()  # the toy draws no plots of its own
    # the synthetic labeler judged the imagined states with the toy's own ground truth
    pairs = F.make_dataset(tmp_path / "run", 5).as_tensordict()
    assert len(pairs) == 5 and pairs.get(keys.OBS).shape == (5, 2, 5, 1)
    audited = AuditLog(tmp_path / "run" / "audit").align(pairs)
    assert torch.allclose(audited.get(keys.TRUE_RETURN).float(), toy_reward(pairs.get(keys.OBS)).sum(-1), atol=1e-5)


def test_toy_domain_runs_the_table_benchmark_into_a_json(tmp_path, load_benchmark):
    table = load_benchmark("maze_lowdim_table")
    overrides = [*TINY, *_toy_overrides(tmp_path)]
    results = tmp_path / "toy_table.json"
    frozen = {"script": table.SCRIPT, "checkpoints": [2], "overrides": overrides}
    rec = table.heldout_run("MoP-RL (toy)", "mop_rl", 100, tmp_path / "runs", frozen, False,
                            lambda s, d: table.compose_mop_rl(s, [2], overrides, d), table.run_mop_rl,
                            table.run_record, results_json=results)
    assert rec["status"] == "finished"
    saved = json.loads(results.read_text())
    (attempt,) = saved["rows"]["MoP-RL (toy)"]["heldout"]["attempts"]
    assert attempt["result"]["eval_seed"] == 20000 and attempt["result"]["episodes"] == 2
    assert 0.0 <= attempt["result"]["success"]["2"] <= 1.0
    assert "| MoP-RL (toy) | 2 |" in table.render(saved)


def test_a_domain_without_ground_truth_reports_the_return_and_refuses_a_synthetic_labeler(tmp_path):
    cfg = _compose(*_toy_overrides(tmp_path), "domain.name=toy_person")
    dom = F.make_domain(cfg)
    assert dom.reward_fn is None and dom.success_fn is None and dom.eval_metric == "eval/return"
    with pytest.raises(F.ConfigError, match="labeler: domain 'toy_person' has no ground-truth reward"):
        F.validate_mop_rl(cfg)  # up front: the synthetic labeler needs one


def test_a_users_domain_module_is_imported_by_name(tmp_path, monkeypatch):
    (tmp_path / "my_domains.py").write_text(
        "from moprl.domains import MazeLowDim, register_domain\n\n"
        "@register_domain\nclass MyMaze(MazeLowDim):\n    name = 'my_maze'\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        cfg = _compose("domain.name=my_maze", "+domain.module=my_domains")
        assert type(F.make_domain(cfg)).__name__ == "MyMaze"
        F.validate_mop_rl(cfg)
    finally:
        DOMAINS.unregister("my_maze")
        sys.modules.pop("my_domains", None)
    with pytest.raises(F.ConfigError, match="domain.module: cannot import 'nowhere_to_be_found'"):
        F.make_domain(_compose("+domain.module=nowhere_to_be_found"))


@pytest.mark.parametrize("override, message", [
    ("domain.name=nowhere", "domain.name must be one of .*'maze_lowdim'"),
    ("domain.obs_dim=3", "domain.obs_dim must be 2"),
    ("domain.action_dim=1", "domain.action_dim must be 2"),
    ("domain.episode_length=7", "domain.episode_length must be 30"),
    ("domain.env.f_max=-1.0", "domain.env: f_max must be a positive finite number"),
    ("+domain.env.colour=red", "domain.env: .*colour"),
])
def test_the_domain_group_is_checked_against_the_domain(override, message):
    with pytest.raises(F.ConfigError, match=message):
        F.validate_mop_rl(_compose(override))


# ------------------------------------------------------------------------------ the registry
def test_registry_maps_names_to_domain_classes():
    assert {"maze_lowdim", "itch", "hopper"} <= set(DOMAINS)
    assert get_domain("itch") is DOMAINS["itch"] and isinstance(make_domain("itch"), DOMAINS["itch"])
    with pytest.raises(KeyError, match="unknown domain 'nowhere'; registered: .*'maze_lowdim'"):
        get_domain("nowhere")
    assert register_domain(ToyLine) is ToyLine  # registering the same class again is a no-op

    class Other(Domain):
        name = "toy_line"

    with pytest.raises(ValueError, match="already"):
        register_domain(Other)
    with pytest.raises(TypeError):
        DOMAINS.register(object)


@pytest.mark.parametrize("name, env_cls, params", [
    ("maze_lowdim", MazeEnv, {"stepping": "coarse", "horizon": 7}),
    ("itch", ItchScratchEnv, {"horizon": 9}),
    ("toy_line", PointLineEnv, {"horizon": 4}),
])
def test_domain_specs_are_the_envs(name, env_cls, params):
    dom = make_domain(name, **params)
    env = dom.make_env(seed=3)
    assert isinstance(env, env_cls) and dom.episode_length == params["horizon"] == env.horizon
    assert dom.observation_spec() == env.observation_spec[keys.OBS]
    assert dom.action_spec() == env.action_spec_unbatched
    assert env.rollout(dom.episode_length + 5).batch_size == (dom.episode_length,)


# ------------------------------------------------------------------------------ the maze, unchanged
def _todays_maze_cost(s: torch.Tensor) -> torch.Tensor:
    """The ground-truth cost exactly as moprl computed it before the domain objects (the spec's formula)."""
    x, y = s[..., 0], s[..., 1]
    left = (x - (-0.15)) ** 2 + 2 * (y - (-0.125)) ** 2 + 0.215 + 0.29125
    middle = (x - 0.15) ** 2 + 2 * (y - 0.125) ** 2 + 0.29125
    right = (x - 0.25) ** 2 + 2 * (y - (-0.25)) ** 2
    return torch.where(x < -0.15, left, torch.where(x < 0.15, middle, right))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_maze_ground_truth_and_success_are_bit_identical_on_a_grid(dtype):
    g = torch.linspace(-0.3, 0.3, 121, dtype=dtype)
    extra = torch.tensor([-0.15, 0.15, 0.25, 0.2, 0.3], dtype=dtype)  # the region borders and the goal
    axis = torch.cat([g, extra])
    grid = torch.stack(torch.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    maze = make_domain("maze_lowdim", stepping="coarse")
    assert torch.equal(maze.reward_fn(grid), -_todays_maze_cost(grid))
    assert torch.equal(maze_reward(grid), -_todays_maze_cost(grid))
    todays_success = ((grid - torch.tensor([0.25, -0.25], dtype=dtype)) ** 2).mean(-1).sqrt() < 0.05
    rollout = TensorDict({keys.NEXT_OBS: grid[:, None, :]}, [grid.shape[0], 1])  # final states [B, T=1]
    assert torch.equal(maze.success_fn(rollout), todays_success)
    assert torch.equal(maze_success(grid), todays_success) and 0 < int(todays_success.sum()) < len(grid)


def test_maze_layout_is_the_envs_and_the_ground_truths():
    lay = make_domain("maze_lowdim").layout
    assert lay == MazeLayout()
    assert (lay.arena_half, lay.walls, lay.goal, lay.start_region) == (ARENA_HALF, PAPER_WALLS, MAZE_GOAL, PAPER_START)
    assert (lay.waypoints, lay.success_distance) == ((MAZE_W1, MAZE_W2), MAZE_SUCCESS_DIST)
    open_maze = make_domain("maze_lowdim", walls=[], goal=[0.2, -0.2])
    assert open_maze.layout.walls == () and open_maze.layout.goal == (0.2, -0.2)
    demo = open_maze.demonstrator(noise_std=0.0, gain=5.0)
    assert demo.controller.waypoints[-1].tolist() == pytest.approx([0.2, -0.2])
    assert make_domain("maze_lowdim", f_max=1.5).reference_policy().f_max == 1.5
    pytest.importorskip("gymnasium")
    assert make_domain("hopper").demonstrator(noise_std=1.0, gain=5.0) is None  # no scripted demonstrator


# ------------------------------------------------------------------------------ what the labeling page shows
def test_render_trajectory_describes_an_imagined_trajectory_as_json():
    path = torch.tensor([[-0.2, 0.0], [-0.1, 0.05], [0.0, 0.1]])
    maze = make_domain("maze_lowdim").render_trajectory(path, torch.zeros(3, 2))
    assert (maze["view"], maze["steps"], maze["goal"]) == ("maze", 3, [0.25, -0.25])
    assert [w["x"] for w in maze["walls"]] == [-0.1, 0.1] and maze["walls"][0]["opening"] == [-0.13, 0.22]
    assert maze["path"] == path.tolist() and maze["actions"] == [[0.0, 0.0]] * 3
    itch = make_domain("itch").render_trajectory(torch.tensor([[0.0, 0.0, 0.1, 0.0], [0.0, 0.0, 0.01, 3.0]]))
    assert (itch["view"], itch["force"]) == ("itch", [0.0, 3.0])
    assert "scratching" not in itch  # the reward's verdict per step is ground truth: the page draws distance and force
    assert itch["distance"] == pytest.approx([0.1, 0.01])
    hopper = make_domain("hopper").render_trajectory(torch.ones(4, 11))
    assert hopper["view"] == "mujoco" and "MuJoCo" in hopper["note"] and hopper["height"] == [1.0] * 4
    toy = make_domain("toy_line").render_trajectory(torch.tensor([[0.1], [0.2]]))
    assert toy["view"] == "states" and toy["states"] == torch.tensor([[0.1], [0.2]]).tolist()
    for page in (maze, itch, hopper, toy):
        assert json.loads(json.dumps(page)) == page
    with pytest.raises(ValueError, match="positions"):
        make_domain("maze_lowdim").render_trajectory(torch.zeros(3, 4))
    with pytest.raises(ValueError, match="actions"):
        make_domain("maze_lowdim").render_trajectory(path, torch.zeros(2, 2))
