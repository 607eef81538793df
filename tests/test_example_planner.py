"""Example 1 (docs/examples/planner_on_maze.py) runs at its tiny budget and fills both TorchRL buffers."""

from __future__ import annotations

import re
import runpy
import sys
from pathlib import Path

import pytest
import torch

from moprl import keys

SCRIPT = Path(__file__).resolve().parents[1] / "docs" / "examples" / "planner_on_maze.py"


@pytest.mark.slow
def test_the_planner_example_collects_transitions_and_candidates(monkeypatch, capsys):
    threads = torch.get_num_threads()
    monkeypatch.setattr(sys, "argv", [str(SCRIPT), "--tiny", "--seed", "1"])
    try:
        ns = runpy.run_path(str(SCRIPT), run_name="__main__")
    finally:
        torch.set_num_threads(threads)
    line = capsys.readouterr().out.strip().splitlines()[-1]
    m = re.fullmatch(r"success_rate=(\S+) episodes=2 transitions=12 candidates=(\d+) env_steps=12", line)
    assert m, line
    assert 0.0 <= float(m[1]) <= 1.0
    T, iterations, m_keep = ns["T"], ns["iterations"], ns["m_keep"]
    assert int(m[2]) == 2 * iterations * m_keep  # one recorded planning call per episode, m_keep per iteration
    cands, trans = ns["candidates"][:], ns["transitions"][:]
    assert cands.get(keys.OBS).shape == (int(m[2]), ns["horizon"], 2)
    assert sorted(cands.get(keys.CEM_ITER).unique().tolist()) == list(range(iterations))
    # each candidate starts where the real episode stood when the planner recorded it
    rows = cands.get(keys.EPISODE_ID) * T + cands.get(keys.STEP_ID)
    torch.testing.assert_close(cands.get(keys.START_OBS), trans.get(keys.OBS)[rows])
    spec = ns["env"].action_spec_unbatched
    assert bool(((trans.get(keys.ACTION) >= spec.low) & (trans.get(keys.ACTION) <= spec.high)).all())
