"""The reward is refitted only when new labels arrived (``retrain_on_same_labels``)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from moprl.algorithms.checkpoint import CheckpointDir

CONF = str(Path(__file__).resolve().parents[1] / "moprl_recipes" / "conf")
TINY = [
    "exploration.num_trajectories=8",
    "dynamics.num_cells=16", "dynamics.depth=1", "dynamics.epochs=2", "dynamics.batch_size=64",
    "reward.num_cells=16", "reward.depth=1", "reward.epochs=3",
    "planner.horizon=4", "planner.iterations=2", "planner.population=16", "planner.elites=4",
    "train.num_episodes=2", "train.queries_per_episode=3", "train.max_queries=3", "train.m_keep=3",
    "train.rnd_update_steps=2", "query.pool_size=6",
    "eval.every=2", "eval.num_rollouts=1",
    "domain.env.horizon=5", "logger=csv", "progress=false", "threads=1",
]


def _states(run_dir: Path) -> list[dict]:
    """The kept checkpoints' states, oldest first (``CheckpointDir`` keeps the last two)."""
    latest = CheckpointDir(run_dir / "checkpoints").latest()
    paths = sorted(latest.parent.glob("ckpt-*"))
    return [torch.load(p / "state.pt", weights_only=True) for p in paths]


@pytest.mark.parametrize("refit", [False, True])
def test_reward_refit_only_on_new_labels(tmp_path, refit):
    from moprl_recipes.mop_rl.main import run

    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("mop_rl", overrides=[*TINY, f"run_dir={tmp_path}", f"train.retrain_on_same_labels={refit}"])
    res = run(cfg)
    assert res["num_queries"] == 3  # the whole budget is spent in episode 1
    ep1, ep2 = _states(tmp_path)[-2:]
    assert (ep1["episode"], ep2["episode"]) == (1, 2)
    same = all(torch.equal(ep1["reward_model"][k], ep2["reward_model"][k]) for k in ep1["reward_model"])
    assert same is not refit
