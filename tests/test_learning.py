"""Slow learning tests: the whole MoP-RL loop learns Maze-LowDim from synthetic preferences.

Every part is real: random exploration in MuJoCo, the dynamics fit, CEM planning in the learned
model, candidates from every CEM iteration, BALD queries, the synthetic labeler, Bradley-Terry
reward training, and success measured by evaluation rollouts on the true env.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

CONF = str(Path(__file__).resolve().parents[1] / "moprl_recipes" / "conf")

REDUCED = [
    "dynamics.num_cells=128", "dynamics.epochs=40",
    "reward.num_cells=128",
    "planner.horizon=15", "planner.iterations=4", "planner.population=100", "planner.elites=10",
    "train.queries_per_episode=5", "train.max_queries=40", "query.pool_size=30",
    "eval.num_rollouts=4", "logger=csv", "progress=false", "threads=1",
]


def _run(run_dir, *overrides):
    from moprl_recipes.mop_rl.main import run

    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("mop_rl", overrides=[*REDUCED, f"run_dir={run_dir}", *overrides])
    return run(cfg)


@pytest.mark.slow
def test_learns_open_maze_from_preferences(tmp_path):
    """No interior walls, 300 exploration trajectories, 8 training rollouts, 40 labels (~2 min)."""
    res = _run(tmp_path, "+domain.env.walls=[]", "exploration.num_trajectories=300", "train.num_episodes=8")
    assert res["num_labels"] > 0
    assert res["eval/success_rate"] > 0.0, res["history"]
