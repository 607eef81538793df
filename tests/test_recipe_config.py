"""Recipe configs: every group composes, and the sweep file names only real parameters."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from moprl_recipes import factories as F

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "moprl_recipes" / "conf")
_MISSING = object()


def _compose(*overrides):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("mop_rl", overrides=list(overrides))


def test_default_config_is_valid():
    F.validate_mop_rl(_compose())


@pytest.mark.parametrize("sweep", sorted((ROOT / "moprl_recipes" / "sweeps").glob("*.yaml")), ids=lambda p: p.name)
def test_sweep_parameters_exist_in_recipe_config(sweep):
    spec = yaml.safe_load(sweep.read_text())
    cfg = _compose()
    assert spec["parameters"], "a sweep without parameters"
    for name, values in spec["parameters"].items():
        assert OmegaConf.select(cfg, name, default=_MISSING) is not _MISSING, f"{sweep.name}: {name} not in config"
        for v in values.get("values", [values.get("value")]):
            F.validate_mop_rl(_compose(f"{name}={v}"))


@pytest.mark.parametrize("group", ["logger=csv", "logger=wandb", "labeler.mode=tie", "query.strategy=random"])
def test_config_groups_compose(group):
    F.validate_mop_rl(_compose(group))


def test_label_noise_reaches_the_reward_trainer_and_is_checked():
    import torch

    from moprl.models import RewardEnsemble

    reward = RewardEnsemble(2, num_members=2, num_cells=8, depth=1)
    plain = F.make_reward_trainer(_compose(), reward, torch.Generator())
    assert plain.loss.label_noise == 0.0
    noisy_cfg = _compose("reward.label_noise=0.1")
    F.validate_mop_rl(noisy_cfg)
    assert F.make_reward_trainer(noisy_cfg, reward, torch.Generator()).loss.label_noise == 0.1
    for bad in ("1.0", "-0.5", "often"):
        with pytest.raises(F.ConfigError, match="reward.label_noise"):
            F.validate_mop_rl(_compose(f"reward.label_noise={bad}"))


def test_reward_bootstrap_reaches_the_trainer_is_checked_and_left_out_of_the_hash():
    import torch

    from moprl.models import RewardEnsemble
    from moprl_recipes.run_identity import config_hash

    reward = RewardEnsemble(2, num_members=2, num_cells=8, depth=1)
    resamples = _compose("reward.bootstrap=null")  # reward/ensemble.yaml's own default
    F.validate_mop_rl(resamples)
    assert F.make_reward_trainer(resamples, reward, torch.Generator()).bootstrap is True
    off = _compose()  # Maze-LowDim's domain file sets reward.bootstrap: false
    F.validate_mop_rl(off)
    assert F.make_reward_trainer(off, reward, torch.Generator()).bootstrap is False
    assert F.make_reward_trainer(_compose("domain=itch"), reward, torch.Generator()).bootstrap is True
    plain = OmegaConf.to_container(resamples, resolve=True)
    assert plain["reward"].pop("bootstrap") is None
    assert config_hash(resamples) == config_hash(plain)  # the null key hashes as an absent one
    assert config_hash(off) != config_hash(resamples)
    with pytest.raises(F.ConfigError, match="reward.bootstrap"):
        F.validate_mop_rl(_compose("reward.bootstrap=sometimes"))


def test_maze_demos_refit_on_the_drex_pairs_and_the_key_is_inert_without_demos():
    from moprl_recipes.run_identity import config_differences, config_hash

    with_demos = _compose("demos=scripted")
    F.validate_mop_rl(with_demos)
    assert with_demos.demos.in_refit is True  # Maze-LowDim's domain file
    assert _compose("demos=scripted", "demos.in_refit=false").demos.in_refit is False  # the command line wins
    assert _compose("domain=itch", "demos=scripted").demos.in_refit is False  # other domains keep the group's
    plain = _compose()
    assert plain.demos.num == 0 and plain.demos.in_refit is True
    bare = OmegaConf.to_container(plain, resolve=True)
    bare["demos"] = {"num": 0}  # what demos/none.yaml alone gives: the hash of every run without demos
    assert config_hash(plain) == config_hash(bare)
    assert config_differences(plain, bare) == []
    assert config_hash(with_demos) != config_hash(_compose("demos=scripted", "demos.in_refit=false"))


def test_dynamics_refit_from_scratch_is_checked_and_left_out_of_the_hash():
    from omegaconf import OmegaConf

    from moprl_recipes.run_identity import config_hash

    F.validate_mop_rl(_compose("train.dynamics_refit_from_scratch=true"))
    plain = OmegaConf.to_container(_compose(), resolve=True)
    assert plain["train"].pop("dynamics_refit_from_scratch") is None
    assert config_hash(_compose()) == config_hash(plain)  # the null key hashes as an absent one
    assert config_hash(_compose()) != config_hash(_compose("train.dynamics_refit_from_scratch=true"))
    with pytest.raises(F.ConfigError, match="train.dynamics_refit_from_scratch"):
        F.validate_mop_rl(_compose("train.dynamics_refit_from_scratch=sometimes"))


@pytest.mark.parametrize("key, good, bads", [
    ("train.dynamics_refit_val_horizon", "20", ("0", "1.5", "true")),
    ("train.dynamics_refit_lr", "1e-4", ("0", "-1e-3", "fast", "true")),
    ("train.loop_draw", "2", ("0", "-1", "1.5", "true")),
])
def test_optional_train_options_are_checked_and_left_out_of_the_hash_while_null(key, good, bads):
    from omegaconf import OmegaConf

    from moprl_recipes.run_identity import config_hash

    F.validate_mop_rl(_compose(f"{key}={good}"))
    plain = OmegaConf.to_container(_compose(), resolve=True)
    assert plain["train"].pop(key.split(".")[1]) is None
    assert config_hash(_compose()) == config_hash(plain)  # the null key hashes as an absent one
    assert config_hash(_compose()) != config_hash(_compose(f"{key}={good}"))
    for bad in bads:
        with pytest.raises(F.ConfigError, match=key):
            F.validate_mop_rl(_compose(f"{key}={bad}"))


def test_refit_lr_reaches_the_refits_trainer_only(tmp_path):
    from moprl.models import DynamicsModel

    cfg = _compose("train.dynamics_refit_lr=1e-4")
    trainer = F.make_refit_trainer(cfg, DynamicsModel(2, 2, num_cells=8, depth=1), None)
    assert trainer.lr == 1e-4 and trainer.optimizer.param_groups[0]["lr"] == 1e-4
    assert F.make_refit_trainer(_compose(), DynamicsModel(2, 2, num_cells=8, depth=1), None).lr == cfg.dynamics.lr
    assert F.make_dynamics_trainer(cfg, DynamicsModel(2, 2, num_cells=8, depth=1), None).lr == cfg.dynamics.lr


def test_to_episode_end_counts_env_steps_and_sets_the_planner():
    import pickle

    import torch

    from moprl import keys
    from moprl.testing import make_toy_model_env

    off, on = _compose(), _compose("planner.to_episode_end=true")
    F.validate_mop_rl(on)
    assert keys.STEP_COUNT not in F.make_env_fn(off)(seed=0).reset().keys()
    make_env = pickle.loads(pickle.dumps(F.make_env_fn(on)))  # collectors ship it to workers
    env = make_env(seed=0)
    td = env.rollout(3)
    assert td.get(keys.STEP_COUNT).flatten().tolist() == [0, 1, 2]
    model_env = make_toy_model_env()
    assert F.make_planner(off, model_env, torch.Generator()).episode_length is None
    assert F.make_planner(on, model_env, torch.Generator()).episode_length == on.domain.episode_length
    with pytest.raises(F.ConfigError, match="planner.to_episode_end"):
        F.validate_mop_rl(_compose("planner.to_episode_end=sometimes"))
