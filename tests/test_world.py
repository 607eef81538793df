"""A learned world: saved once, loaded with checks, used by later runs with no exploration of their own."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from moprl import keys
from moprl.domains import make_domain
from moprl.models import DynamicsModel
from moprl.world import WorldMismatchError, describe_specs, load_world, save_world
from moprl_recipes.factories import ConfigError

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "moprl_recipes" / "conf")
sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_mop_rl import TINY  # noqa: E402


def _rb(n: int = 50) -> TensorDictReplayBuffer:
    return TensorDictReplayBuffer(storage=LazyTensorStorage(n))


@pytest.fixture
def saved(tmp_path):
    maze = make_domain("maze_lowdim", stepping="coarse", horizon=6)
    env = maze.make_env(seed=0)
    rb = _rb()
    rb.extend(env.rollout(6).exclude("done", "terminated", "truncated"))
    torch.manual_seed(0)
    dyn = DynamicsModel(2, 2, num_cells=16, depth=1)
    folder = save_world(tmp_path / "w", dyn, rb, env=env, domain=maze, env_steps=6, config_hash="h0",
                        config={"seed": 0}, metrics={"val/loss": 0.5})
    return folder, maze, env, dyn, rb


def test_a_saved_world_loads_whole_and_each_load_is_its_own_copy(saved):
    folder, maze, env, dyn, rb = saved
    a, b = load_world(folder, env=env, domain=maze), load_world(folder, env=env, domain=maze)
    for name, t in dyn.state_dict().items():
        assert torch.equal(a.dynamics.state_dict()[name], t)
    assert (a.env_steps, a.config_hash, a.config, a.metrics) == (6, "h0", {"seed": 0}, {"val/loss": 0.5})
    got = a.load_transitions(_rb(100))
    assert len(got) == 6 and torch.equal(got[:6]["observation"], rb[:6]["observation"])
    with torch.no_grad():  # a user refitting the dynamics changes only its own copy
        next(a.dynamics.parameters()).add_(1.0)
    assert not torch.equal(next(a.dynamics.parameters()), next(b.dynamics.parameters()))
    assert torch.equal(next(b.dynamics.parameters()), next(load_world(folder).dynamics.parameters()))


def test_a_world_refuses_another_domain_parameter_spec_or_format_and_names_what_differs(saved, tmp_path):
    folder, maze, env, _, _ = saved
    with pytest.raises(WorldMismatchError, match=r"domain parameter stepping \(world 'coarse', here 'faithful'\)"):
        load_world(folder, domain=make_domain("maze_lowdim", stepping="faithful", horizon=6))
    strong = make_domain("maze_lowdim", stepping="coarse", horizon=6, f_max=3.0)
    with pytest.raises(WorldMismatchError, match=r"action spec 'action' \(world .*2\.0.*here .*3\.0"):
        load_world(folder, env=strong.make_env(seed=0))
    with pytest.raises(WorldMismatchError, match=r"domain \(world 'maze_lowdim', here 'itch'\)"):
        load_world(folder, domain=make_domain("itch"))
    # a world made on the maze's old physics serves no run on the fixed one (and the other way round)
    old = make_domain("maze_lowdim", stepping="coarse", horizon=6, physics_version=1)
    with pytest.raises(WorldMismatchError, match=r"domain parameter physics_version \(world 2, here 1\)"):
        load_world(folder, domain=old)
    meta = json.loads((folder / "world.json").read_text())
    meta["format"] = 99
    (folder / "world.json").write_text(json.dumps(meta))
    with pytest.raises(WorldMismatchError, match="format 99"):
        load_world(folder)
    with pytest.raises(FileNotFoundError, match="holds no world"):
        load_world(tmp_path / "nothing")


def test_the_users_goal_is_not_part_of_the_world(saved):
    folder, maze, env, _, _ = saved
    other = make_domain("maze_lowdim", stepping="coarse", horizon=6, goal=[0.25, 0.25])
    assert "goal" in type(other).user_params
    assert load_world(folder, env=other.make_env(seed=0), domain=other).domain == "maze_lowdim"
    assert describe_specs(env)["action"]["action"]["high"] == [2.0, 2.0]


# ------------------------------------------------------------------------------------------------ the recipe
def _compose(*overrides):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("mop_rl", overrides=[*TINY, *overrides])


def _files(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.blake2b(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_run_on_a_given_world_explores_nothing_and_leaves_the_world_unchanged(tmp_path):
    from moprl_recipes.mop_rl.main import run

    first = run(_compose(f"run_dir={tmp_path / 'maker'}", f"worlds_dir={tmp_path / 'worlds'}"))
    world = Path(first["world"])
    assert first["env_steps_exploration"] == 12 * 6 and not first["world_given"]
    before = _files(world)
    # another user (another config: refits the dynamics online, other query settings) on that world
    second = run(_compose(f"run_dir={tmp_path / 'user'}", f"world={world}", "train.dynamics_update_every=1",
                          "exploration.num_trajectories=999", "query.pool_size=8"))
    assert second["env_steps_exploration"] == 0 and second["env_steps"] == second["env_steps_training"]
    assert second["world"] == str(world) and second["world_given"] and second["world_env_steps"] == 12 * 6
    assert second["config"]["exploration"]["num_trajectories"] == 12  # the world's settings are the run's
    assert _files(world) == before  # the online refits changed the run's own copy only
    # by name under worlds_dir
    third = run(_compose(f"run_dir={tmp_path / 'named'}", f"worlds_dir={tmp_path / 'worlds'}", f"world={world.name}"))
    assert third["world"] == str(world) and third["env_steps_exploration"] == 0


def test_a_world_of_another_seed_or_no_world_at_all_is_refused_up_front(tmp_path):
    from moprl_recipes.mop_rl.main import run

    world = Path(run(_compose(f"run_dir={tmp_path / 'maker'}", f"worlds_dir={tmp_path / 'worlds'}"))["world"])
    with pytest.raises(ConfigError, match="made with seed 0; this run has seed 1"):
        run(_compose(f"run_dir={tmp_path / 'b'}", f"world={world}", "seed=1"))
    with pytest.raises(ConfigError, match="no world there"):
        run(_compose(f"run_dir={tmp_path / 'c'}", f"world={tmp_path / 'missing'}"))
    cmd = [sys.executable, "-m", "moprl_recipes.mop_rl", *TINY, f"run_dir={tmp_path / 'd'}",
           f"world={world}", "domain.env.f_max=3.0"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 2, out.stderr[-2000:]
    assert "domain parameter f_max (world 2.0, here 3.0)" in out.stderr
    assert not (tmp_path / "d" / "checkpoints").exists()


def test_two_users_train_at_once_on_one_world_and_each_reward_learns_only_its_own_labels(tmp_path):
    """Users A and C (goals in opposite rooms) in two processes at once on one world: each run's labels are
    its own user's (a perfect labeler's verdicts under that user's cost, not the other's), and the
    reward ensembles differ."""
    from moprl.preferences.dataset import PreferenceDataset
    from moprl_recipes.mop_rl.main import run

    world = Path(run(_compose(f"run_dir={tmp_path / 'maker'}", f"worlds_dir={tmp_path / 'worlds'}"))["world"])
    procs = {}
    for user in ("A", "C"):
        cmd = [sys.executable, "-m", "moprl_recipes.mop_rl", *TINY, f"run_dir={tmp_path / user}", f"world={world}",
               f"+domain.user={user}", "train.num_episodes=4", "train.max_queries=8"]
        procs[user] = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for proc in procs.values():
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-3000:]
    domains = {u: make_domain("maze_lowdim", stepping="coarse", horizon=6).for_user(u) for u in ("A", "C")}
    verdicts = {}
    for user in ("A", "C"):
        res = json.loads((tmp_path / user / "results.json").read_text())
        assert res["world"] == str(world) and res["env_steps_exploration"] == 0
        pairs = PreferenceDataset(tmp_path / user / "preferences").as_tensordict(answered_only=True)
        assert len(pairs) == res["num_labels"] > 0
        obs = pairs.get(keys.OBS)  # [N, 2, H, D]
        returns = {u: d.reward_fn(obs, None).sum(-1) for u, d in domains.items()}  # [N, 2] under each user's cost
        label = pairs.get(keys.PREF_LABEL)
        verdicts[user] = {u: (r[:, 0] > r[:, 1]).float() for u, r in returns.items()}
        decided = returns[user][:, 0] != returns[user][:, 1]
        assert torch.equal(label[decided], verdicts[user][user][decided]), f"user {user}'s labels are not its own"
    # the two users disagree on some of these pairs, so the test sees a label that crossed over
    assert any(not torch.equal(v["A"], v["C"]) for v in verdicts.values())
    rewards = [torch.load(sorted((tmp_path / u / "checkpoints").glob("ckpt-*/state.pt"))[-1],
                          weights_only=True)["reward_model"] for u in ("A", "C")]
    assert rewards[0].keys() == rewards[1].keys()
    assert any(not torch.equal(rewards[0][k], rewards[1][k]) for k in rewards[0] if torch.is_tensor(rewards[0][k]))


def test_loop_draws_share_the_seeds_world_and_differ_only_in_the_loop(tmp_path):
    """``train.loop_draw=k``: the world of the seed unchanged; the loop's queries are another draw, and a repeat of
    one draw gives the same run (so draws of one seed measure the loop's variance, not the world's)."""
    from moprl.preferences.dataset import PreferenceDataset
    from moprl_recipes.mop_rl.main import run

    worlds = f"worlds_dir={tmp_path / 'worlds'}"
    own = run(_compose(f"run_dir={tmp_path / 'own'}", worlds))
    world = Path(own["world"])
    before = _files(world)
    draws = {k: run(_compose(f"run_dir={tmp_path / f'draw{k}_{i}'}", worlds, f"train.loop_draw={k}"))
             for k, i in ((1, 0), (2, 0))}
    again = run(_compose(f"run_dir={tmp_path / 'draw1_1'}", worlds, "train.loop_draw=1"))
    assert {r["world"] for r in (*draws.values(), again)} == {str(world)} and _files(world) == before
    assert own["loop_draw"] is None and draws[1]["loop_draw"] == 1
    assert len({own["config_hash"], draws[1]["config_hash"], draws[2]["config_hash"]}) == 3

    def pairs(name):
        return PreferenceDataset(tmp_path / name / "preferences").as_tensordict()

    mine, first, second, repeat = (pairs(n) for n in ("own", "draw1_0", "draw2_0", "draw1_1"))
    assert len(mine) == len(first) == len(second) > 0
    assert not torch.equal(mine["observation"], first["observation"])
    assert not torch.equal(first["observation"], second["observation"])
    assert torch.equal(first["observation"], repeat["observation"])
    assert again["history"][-1]["eval/return"] == draws[1]["history"][-1]["eval/return"]
