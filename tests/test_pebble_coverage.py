"""benchmarks/pebble_coverage.py: goal states per phase, read from a real (tiny) PEBBLE run folder."""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import pebble_coverage as pc  # noqa: E402
from moprl.domains.maze import MazeLayout  # noqa: E402

TINY = [
    "unsup.num_episodes=4", "unsup.random_episodes=2",
    "train.num_episodes=4", "train.batch_size=16", "train.reset_updates=3",
    "sac.num_cells=16", "sac.depth=1", "reward.num_cells=16", "reward.depth=1", "reward.max_epochs=3",
    "reward.min_epochs=0", "feedback.queries_per_feed=3", "feedback.feed_every=2", "feedback.max_queries=5",
    "feedback.segment_len=6", "domain.env.horizon=6", "eval.episodes=[2,4]", "eval.num_rollouts=2",
    "logger=csv", "progress=false", "threads=1",
]


def test_goal_states_are_counted_per_phase_from_the_saved_buffer(tmp_path, monkeypatch):
    from moprl_recipes.pebble.main import run

    with initialize_config_dir(config_dir=str(ROOT / "moprl_recipes" / "conf"), version_base="1.3"):
        run(compose("pebble", overrides=[*TINY, f"run_dir={tmp_path}"]))
    row = pc.coverage(tmp_path)
    assert row["env_steps_unsup"] == 4 * 6 and row["env_steps_training"] == 4 * 6
    assert set(row["success"]) == {"2", "4"} and row["physics_version"] == 2
    # the count is the success rule over each phase's states: the run's own states, recomputed here
    states = pc.last_transitions(tmp_path).get(("next", "observation")).reshape(-1, 2)[:48]
    goal = torch.tensor([0.25, -0.25])
    near = ((states - goal) ** 2).mean(-1).sqrt() < 0.05
    assert row["goal_states_unsup"] == int(near[:24].sum()) and row["goal_states_training"] == int(near[24:].sum())
    # a success rule that holds everywhere counts every state of each phase, and no more
    monkeypatch.setattr(MazeLayout, "success", lambda self, s: torch.ones(s.shape[:-1], dtype=torch.bool))
    row = pc.coverage(tmp_path)
    assert (row["goal_states_unsup"], row["goal_states_training"]) == (24, 24)
