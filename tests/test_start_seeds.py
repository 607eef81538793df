"""``exploration.start_seeds`` / ``train.start_seeds``: which env seeds a run's episodes start from."""

from __future__ import annotations

import pytest
import torch
from hydra import compose, initialize_config_dir
from test_mop_rl import CONF, _cfg, _run

from moprl import keys
from moprl_recipes import factories as F


def _first_obs(cfg, seed: int) -> torch.Tensor:
    env = F.make_env_fn(cfg, count_steps=False)(seed=seed)
    try:
        return env.reset()[keys.OBS]
    finally:
        env.close()


def test_offset_seeds_shift_the_next_seeds_starts_and_independent_ones_do_not():
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("mop_rl")
    for use in ("train", "exploration", "demos"):
        assert F.env_seed_base(1, use) == F.env_seed_base(0, use) + 1 == F.env_seed_base(1, use, "offset")
        bases = [F.env_seed_base(s, use, "independent") for s in range(50)]
        assert len(set(bases)) == 50 and all(0 <= b < 2**31 - 2**20 for b in bases)
        assert min(abs(a - b) for i, a in enumerate(bases) for b in bases[i + 1:]) > 30  # no shared episodes
    # offset: seed 1's first training episode starts where seed 0's second did
    assert torch.equal(_first_obs(cfg, F.env_seed_base(1, "train")), _first_obs(cfg, F.env_seed_base(0, "train") + 1))
    assert not torch.equal(_first_obs(cfg, F.env_seed_base(1, "train", "independent")),
                           _first_obs(cfg, F.env_seed_base(0, "train", "independent") + 1))
    with pytest.raises(ValueError, match="start_seeds"):
        F.env_seed_base(0, "train", "shuffled")
    with pytest.raises(ValueError, match="use"):
        F.env_seed_base(0, "eval")


def test_a_run_with_independent_starts_starts_its_episodes_there(tmp_path):
    from moprl.algorithms.checkpoint import CheckpointDir, load_replay_buffer

    cfg = _cfg(tmp_path, "train.start_seeds=independent", "exploration.start_seeds=independent")
    res = _run(cfg)
    buffer = F.make_transitions_buffer(F.transitions_capacity(cfg))
    load_replay_buffer(CheckpointDir(tmp_path / "checkpoints").latest() / "transitions", buffer)
    obs = buffer[: len(buffer)][keys.OBS]
    horizon, explored = int(cfg.domain.episode_length), int(cfg.exploration.num_trajectories)
    assert obs.shape[0] == (explored + res["episodes"]) * horizon
    starts = obs[::horizon]
    world = F.env_seed_base(cfg.seed, "exploration", "independent")
    train = F.env_seed_base(cfg.seed, "train", "independent")
    assert torch.allclose(starts[0], _first_obs(cfg, world).reshape(-1))  # the first exploration trajectory
    for e in range(res["episodes"]):  # every training episode
        assert torch.allclose(starts[explored + e], _first_obs(cfg, train + e).reshape(-1))
    # the keys are in the run's and the world's identity only when set: null ones leave both as before the keys
    from omegaconf import open_dict

    from moprl_recipes.run_identity import config_hash
    from moprl_recipes.worlds import world_dir

    plain, before = (_cfg(tmp_path, "train.start_seeds=null", "exploration.start_seeds=null") for _ in range(2))
    with open_dict(before):
        del before.train.start_seeds, before.exploration.start_seeds
    assert config_hash(plain) == config_hash(before) != res["config_hash"]
    assert world_dir(plain) == world_dir(before) != world_dir(cfg)


def test_start_seeds_are_checked_up_front(tmp_path):
    with pytest.raises(F.ConfigError, match="train.start_seeds"):
        F.validate_mop_rl(_cfg(tmp_path, "train.start_seeds=shuffled"))
    with pytest.raises(F.ConfigError, match="exploration.start_seeds"):
        F.validate_mop_rl(_cfg(tmp_path, "exploration.start_seeds=1"))


def test_pebble_checks_the_key_and_starts_its_episodes_from_it(tmp_path):
    from test_pebble import _cfg as _pebble_cfg
    from test_pebble import _run as _pebble_run
    from test_pebble_resume import _transitions

    from moprl_recipes.pebble.main import validate_pebble

    with pytest.raises(F.ConfigError, match="train.start_seeds"):
        validate_pebble(_pebble_cfg(tmp_path / "bad", "train.start_seeds=shuffled"))
    # the maze's domain file sets `independent`; PEBBLE keeps null (its frozen rows' starts) unless told
    assert _pebble_cfg(tmp_path / "x").train.start_seeds is None
    cfg = _pebble_cfg(tmp_path / "run", "train.start_seeds=independent")
    res = _pebble_run(cfg)
    horizon = int(cfg.domain.episode_length)
    starts = _transitions(tmp_path / "run")[keys.OBS][::horizon]
    base = F.env_seed_base(cfg.seed, "train", "independent")
    assert starts.shape[0] == cfg.unsup.num_episodes + res["episodes"]
    for e in range(starts.shape[0]):  # the unsupervised episodes and the training ones
        assert torch.allclose(starts[e], _first_obs(cfg, base + e).reshape(-1))
